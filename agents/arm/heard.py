"""What the operator said, decoded: the commands a run carries out, as an iterable of :class:`Heard`.

A run (:func:`agents.arm.session.run_session`) takes any iterable of ``Heard``, so
any front end plugs in: typed sentences (:func:`from_sentences`), recorded clips
decoded by a recognizer (:func:`from_files`), a live microphone and camera
(:func:`from_live`, over what ``navir_avsr.live.listen`` yields), or any decoder of
``navir_avsr.Recognition`` objects (:meth:`Heard.from_recognition`).

A ``Heard`` with no command (nothing understood, speech outside the grammar, an
unreadable clip) or one that is not ``reliable`` (the decoder had to guess:
``Recognition.reliable``) is reported and not carried out unless the operator
confirms it (:mod:`agents.arm.session`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navir_avsr.lang.grammar import Command, GrammarError, parse
from navir_avsr.media.spec import FPS, SAMPLE_RATE

__all__ = ["Heard", "from_sentences", "from_files", "from_live"]


@dataclass(frozen=True)
class Heard:
    """One decoded command.

    Attributes:
        source: where it came from (``sentence``, a file name, ``live`` and the time on the stream).
        sentence: the decoded sentence ("" when nothing was decoded).
        command: its :class:`~navir_avsr.lang.grammar.Command`, or None when nothing usable was heard.
        reliable: whether the decoder reached it without guessing.
        note: why it is unreliable or has no command.
    """

    source: str
    sentence: str
    command: Command | None
    reliable: bool
    note: str = ""

    @classmethod
    def from_recognition(cls, recognition: Any, source: str) -> Heard:
        """A ``navir_avsr.Recognition`` as heard (its ``sentence``, ``command``, ``reliable``, ``fallback``,
        ``greedy``)."""
        r = recognition
        note = "" if r.reliable else (f"the decoder forced a sentence ({r.fallback})" if r.fallback else
                                      f"the unconstrained reading was {r.greedy!r}")
        if r.command is None:
            note = note or "the decoded sentence is no command"
        return cls(source, r.sentence, r.command, bool(r.reliable) and r.command is not None, note)

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "sentence": self.sentence,
                "command": None if self.command is None else self.command.to_dict(), "reliable": self.reliable,
                "note": self.note}


def from_sentences(sentences: Iterable[str]) -> Iterator[Heard]:
    """Typed sentences: reliable when in the grammar, else no command (the note names the bad word)."""
    for text in sentences:
        sentence = " ".join(str(text).lower().split())
        try:
            yield Heard("sentence", sentence, parse(sentence), True)
        except GrammarError as exc:
            yield Heard("sentence", sentence, None, False, str(exc))


def _read(wav: Path | None, video: Path | None):
    from navir_avsr.media.io import read_audio, read_video, resample_frames

    audio = read_audio(wav, SAMPLE_RATE) if wav is not None else None
    frames = None
    if video is not None:
        frames, fps = read_video(video, gray=True)
        frames = resample_frames(frames, fps, FPS)  # the model reads 25 fps
    return audio, frames


def from_files(clips: Sequence[tuple[str | os.PathLike | None, str | os.PathLike | None]],
               recognizer: Any) -> Iterator[Heard]:
    """Recorded clips ``(wav, mp4)`` (either may be None) decoded by ``recognizer`` (a ``navir_avsr.Recognizer``).

    A clip that cannot be read or decoded (missing, corrupt, silent, too long) yields a ``Heard``
    with no command and the reason, and the next clip follows.
    """
    from navir_avsr.media.io import MediaError
    from navir_avsr.model.recognizer import RecognitionError

    for wav, video in clips:
        w = Path(wav) if wav is not None else None
        v = Path(video) if video is not None else None
        source = " + ".join(str(p) for p in (w, v) if p is not None)
        try:
            audio, frames = _read(w if recognizer.needs_audio else None, v if recognizer.needs_video else None)
            r = recognizer.recognize(audio, SAMPLE_RATE, frames)
        except (MediaError, RecognitionError) as exc:
            yield Heard(source, "", None, False, f"cannot decode: {exc}")
            continue
        yield Heard.from_recognition(r, source)


def from_live(items: Iterable[Any], *, on_notice: Callable[[Any], None] | None = None) -> Iterator[Heard]:
    """What a live front end (``navir_avsr.live.listen``) yields, as heard commands.

    Each of its heard commands (an object with ``sentence``, ``command``, ``confirm`` and ``why``)
    becomes a ``Heard`` that is reliable only when it needs no confirmation (the decoder was sure and
    the lips were seen; ``why`` becomes the note); its source is ``live``, with where the speech lies on
    the stream's audio clock when the item says (``t_start``, ``t_end``: ``live 12.48-13.21 s``).
    Anything else it yields (a notice: the camera lost, no speech) goes to ``on_notice`` and is no command.
    """
    for item in items:
        if all(hasattr(item, a) for a in ("sentence", "command", "confirm", "why")):
            note = "; ".join(str(w) for w in item.why)
            if item.command is None:
                note = note or "the decoded sentence is no command"
            t0, t1 = getattr(item, "t_start", None), getattr(item, "t_end", None)
            source = "live" if t0 is None or t1 is None else f"live {t0:.2f}-{t1:.2f} s"
            yield Heard(source, str(item.sentence), item.command, not item.confirm and item.command is not None, note)
        elif on_notice is not None:
            on_notice(item)
