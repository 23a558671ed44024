"""The audio-visual clip: one spoken sentence as waveform, lip frames and word timings.

On disk a clip ``<id>`` is four files side by side::

    <id>.wav    16-bit PCM mono at ``sample_rate``
    <id>.mp4    H.264 lip-region video at ``fps`` (grayscale content)
    <id>.align  GRID-style word alignment: ``start end word`` per line, in
                GRID's units of 1/25000 s, with ``sil`` before and after
    <id>.json   one JSON line: sentence, speaker, fps, sample rate, frame size, noise, SNR

Saving writes each file under a temporary name and renames it, so a reader
never sees a half-written clip.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from navir_avsr.runtime.atomic import atomic_write  # re-exported: the clip's files are written with it

from .io import MediaError, read_audio, read_video, write_video, write_wav

__all__ = ["WordSpan", "Clip", "ALIGN_UNITS_PER_SECOND", "read_align", "write_align", "atomic_write"]

#: GRID's .align files count time in 1/25000 s (1000 units per 25 fps frame).
ALIGN_UNITS_PER_SECOND = 25000


@dataclass(frozen=True)
class WordSpan:
    """A word and its start and end time in seconds."""

    word: str
    start: float
    end: float


@dataclass(frozen=True, eq=False)
class Clip:
    """One utterance as the recognizer sees it.

    Attributes:
        audio: float32 mono waveform in [-1, 1].
        sample_rate: samples per second of ``audio``.
        frames: uint8 lip-region frames, (T, H, W).
        fps: frames per second of ``frames``.
        sentence: what was said (lower-case words).
        words: word timings, in order, excluding silences.
        speaker: the speaker's id.
        noise: name of the noise mixed in, or None for a clean clip.
        snr_db: the mixing SNR in dB, or None for a clean clip.
    """

    audio: np.ndarray
    sample_rate: int
    frames: np.ndarray
    fps: float
    sentence: str
    words: tuple[WordSpan, ...] = ()
    speaker: str = ""
    noise: str | None = None
    snr_db: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.audio.ndim != 1 or self.audio.dtype != np.float32:
            raise ValueError(f"audio must be 1-D float32, got {self.audio.dtype} {self.audio.shape}")
        if self.frames.ndim != 3 or self.frames.dtype != np.uint8:
            raise ValueError(f"frames must be uint8 (T, H, W), got {self.frames.dtype} {self.frames.shape}")
        if self.sample_rate <= 0 or self.fps <= 0:
            raise ValueError("sample_rate and fps must be positive")

    @property
    def duration(self) -> float:
        """Length of the audio in seconds."""
        return self.audio.size / self.sample_rate

    @property
    def frame_size(self) -> tuple[int, int]:
        return int(self.frames.shape[1]), int(self.frames.shape[2])

    def with_audio(self, audio: np.ndarray, *, noise: str | None = None, snr_db: float | None = None) -> Clip:
        """A copy with another waveform (same length), e.g. after mixing noise."""
        if audio.shape != self.audio.shape:
            raise ValueError(f"new audio has shape {audio.shape}, clip has {self.audio.shape}")
        return replace(self, audio=audio.astype(np.float32, copy=False), noise=noise, snr_db=snr_db)

    # -- disk ----------------------------------------------------------------
    def record(self) -> dict[str, Any]:
        """The JSON-serialisable description written beside the media files."""
        return {
            "sentence": self.sentence,
            "speaker": self.speaker,
            "sample_rate": self.sample_rate,
            "fps": self.fps,
            "frame_size": list(self.frame_size),
            "n_frames": int(len(self.frames)),
            "n_samples": int(self.audio.size),
            "noise": self.noise,
            "snr_db": self.snr_db,
            "words": [[w.word, round(w.start, 5), round(w.end, 5)] for w in self.words],
            **({"meta": self.meta} if self.meta else {}),
        }

    def save(self, directory: str | os.PathLike, clip_id: str) -> dict[str, Path]:
        """Write ``<id>.wav``, ``<id>.mp4``, ``<id>.align`` and ``<id>.json`` atomically.

        Returns:
            the paths written, by extension.
        """
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        paths = {ext: d / f"{clip_id}.{ext}" for ext in ("wav", "mp4", "align", "json")}
        atomic_write(paths["wav"], lambda p: write_wav(p, self.audio, self.sample_rate))
        atomic_write(paths["mp4"], lambda p: write_video(p, self.frames, self.fps))
        atomic_write(paths["align"], lambda p: write_align(p, self.words, self.duration))
        # The JSON line goes last: its presence marks a complete clip.
        atomic_write(paths["json"], lambda p: Path(p).write_text(json.dumps(self.record()) + "\n"))
        return paths

    @classmethod
    def load(cls, directory: str | os.PathLike, clip_id: str) -> Clip:
        """Read a clip written by :meth:`save` (video frames come back through H.264, so lossy).

        Raises:
            MediaError: a file is missing or unreadable.
        """
        d = Path(directory)
        meta_path = d / f"{clip_id}.json"
        if not meta_path.is_file():
            raise MediaError(f"{meta_path}: no such clip (the .json line marks a complete clip)")
        try:
            rec = json.loads(meta_path.read_text())
        except json.JSONDecodeError as exc:
            raise MediaError(f"{meta_path}: corrupt clip record ({exc})") from exc
        sr = int(rec["sample_rate"])
        audio = read_audio(d / f"{clip_id}.wav", sample_rate=sr)
        frames, fps = read_video(d / f"{clip_id}.mp4", gray=True, size=rec.get("frame_size"))
        words = tuple(WordSpan(w, float(s), float(e)) for w, s, e in rec.get("words", ()))
        if not words and (d / f"{clip_id}.align").is_file():
            words = tuple(read_align(d / f"{clip_id}.align"))
        return cls(
            audio=audio,
            sample_rate=sr,
            frames=frames,
            fps=float(rec.get("fps", fps)),
            sentence=rec["sentence"],
            words=words,
            speaker=rec.get("speaker", ""),
            noise=rec.get("noise"),
            snr_db=rec.get("snr_db"),
            meta=rec.get("meta", {}),
        )


def write_align(path: str | os.PathLike, words: Sequence[WordSpan], duration: float) -> None:
    """Write a GRID-style .align (``sil`` fills the gaps before and after the words)."""
    u = ALIGN_UNITS_PER_SECOND
    lines: list[str] = []
    t = 0
    for w in words:
        s, e = int(round(w.start * u)), int(round(w.end * u))
        if s > t:
            lines.append(f"{t} {s} sil")
        lines.append(f"{s} {e} {w.word}")
        t = e
    end = int(round(duration * u))
    if end > t:
        lines.append(f"{t} {end} sil")
    Path(path).write_text("\n".join(lines) + "\n")


def read_align(path: str | os.PathLike) -> list[WordSpan]:
    """Read a GRID-style .align file; ``sil`` and ``sp`` entries are dropped.

    Raises:
        MediaError: a line that is not ``start end word``.
    """
    out: list[WordSpan] = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        try:
            s, e, word = int(parts[0]), int(parts[1]), parts[2]
        except (IndexError, ValueError) as exc:
            raise MediaError(f"{path}:{n}: expected 'start end word', got {line!r}") from exc
        if word in ("sil", "sp"):
            continue
        out.append(WordSpan(word, s / ALIGN_UNITS_PER_SECOND, e / ALIGN_UNITS_PER_SECOND))
    return out
