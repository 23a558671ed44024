"""Finding each command in the stream: voice-activity detection, or a push-to-talk key.

Both work on 10 ms audio frames (:data:`FRAME_S`, the recognizer's spectrogram hop) and say, at
the frame where they know it, that an utterance is there (:class:`Utterance`) or that what they
heard is not a command (:class:`Rejected`).

The voice-activity detector, :class:`EnergyVad`: the frame's energy after pre-emphasis, against a
noise floor tracked as the minimum of the 50 ms smoothed energy over the last ``floor_window_s``
(minimum statistics: speech always has pauses, so the floor follows the background, and a
machine that starts running becomes the new floor within that window). Speech begins ``on_db``
above the floor and goes on while frames stay ``off_db`` above it (hysteresis). It endpoints clean or
moderately noisy speech to the frame, and cannot hear speech under loud machinery: there the
listening loop relies on the trained detector of :mod:`.vad` (or the push-to-talk key).

:class:`VadSegmenter`, the endpointer, turns voiced frames into utterances at three stages
(:data:`STAGES`):

* speech starts after ``onset_s`` of voiced frames (a click is no onset);
* ``probe``: after ``probe_s`` of silence it offers the utterance so far; the loop decodes it
  at once;
* ``quiet``: if the silence reaches ``quiet_s``, it offers it again; if the decode of the probe
  was sure of a whole sentence, the loop takes it (:meth:`VadSegmenter.accept`). No NAVIR
  sentence is the start of another, so a sure, complete sentence followed by a silence is the
  end of the command: this is how the end of speech reaches a printed command in well under the
  ``hangover_s`` a silence-only endpointer must wait (pauses inside a command reach 0.15 s).
  The decode runs while the silence between the two stages arrives, and ``quiet_s`` is longer
  than the closures of stop consonants inside words (30-50 ms), where a decoder can be sure of
  a sentence it has only half heard;
* ``final``: after ``hangover_s`` of silence the utterance is over, with the pauses longer than
  ``split_gap_s`` inside it, where two commands run together may be split;
* speech shorter than ``min_speech_s`` (a cough, a knock; the shortest command lasts 0.34 s) is
  rejected as ``too short``; speech longer than ``max_speech_s`` as ``too long`` (nothing is
  decoded until the next silence).

:class:`PushToTalk`: each key press toggles; the utterance is what lies between the two presses,
trimmed to its voiced frames where the detector can hear them, decided as soon as the audio
reaches the second press.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from navir_avsr.media.spec import SAMPLE_RATE

__all__ = ["FRAME_S", "FRAME_SAMPLES", "QUIET_FLOOR_DB", "MAX_BACKDATE_S", "EnergyVad", "Utterance", "Rejected",
           "Decision", "VadSegmenter", "PushToTalk", "REJECTIONS", "STAGES"]

#: Length of one VAD frame in seconds, and in samples.
FRAME_S: float = 0.01
FRAME_SAMPLES: int = int(round(FRAME_S * SAMPLE_RATE))
#: The stages at which an utterance is offered (see the module docstring).
STAGES: tuple[str, ...] = ("probe", "quiet", "final")
#: An :class:`EnergyVad` floor (dBFS, after pre-emphasis) below which the room is quiet: the energy
#: detector hears the voice there, to the frame (louder rooms drown it).
QUIET_FLOOR_DB: float = -50.0
#: How far before the detector's onset a faster one's may start an utterance (:meth:`VadSegmenter.step`).
MAX_BACKDATE_S: float = 0.2
#: Why heard sound is not a command.
REJECTIONS: tuple[str, ...] = ("too short", "too long", "no speech")


class EnergyVad:
    """Call with each :data:`FRAME_SAMPLES`-sample frame in order; returns whether it is voiced.

    Args:
        on_db: dB above the floor that starts speech.
        off_db: dB above the floor that keeps it going.
        min_db: frames quieter than this (dBFS, after pre-emphasis) are never speech.
        floor_window_s: the floor is the minimum smoothed energy of this much of the past.
    """

    def __init__(self, on_db: float = 10.0, off_db: float = 6.0, min_db: float = -60.0,
                 floor_window_s: float = 3.0) -> None:
        if not on_db >= off_db > 0:
            raise ValueError("need on_db >= off_db > 0")
        self.on_db, self.off_db, self.min_db = float(on_db), float(off_db), float(min_db)
        self._window = max(1, int(round(floor_window_s / FRAME_S)))
        self._last = 0.0  # the previous sample, for pre-emphasis across frames
        self._recent: deque[float] = deque(maxlen=5)  # 50 ms of energies (dB)
        self._mins: deque[tuple[int, float]] = deque()  # monotonic deque: the window's minimum first
        self._j = 0
        self._speaking = False
        self.energy_db = -120.0
        self.floor_db = -120.0
        #: Where the current voiced run began (seconds of frames given), None while silent.
        self.onset_s: float | None = None

    def __call__(self, frame: np.ndarray) -> bool:
        x = np.asarray(frame, np.float32)
        y = np.empty_like(x)
        y[0] = x[0] - 0.97 * self._last
        y[1:] = x[1:] - 0.97 * x[:-1]
        self._last = float(x[-1]) if x.size else self._last
        e = 10.0 * np.log10(float(np.mean(np.square(y, dtype=np.float64))) + 1e-12)
        self._recent.append(e)
        smooth = float(np.mean(self._recent))
        while self._mins and self._mins[-1][1] >= smooth:
            self._mins.pop()
        self._mins.append((self._j, smooth))
        while self._mins[0][0] <= self._j - self._window:
            self._mins.popleft()
        self._j += 1
        self.energy_db, self.floor_db = e, self._mins[0][1]
        margin = self.off_db if self._speaking else self.on_db
        was = self._speaking
        self._speaking = e > self.min_db and e > self.floor_db + margin
        if not self._speaking:
            self.onset_s = None
        elif not was:
            self.onset_s = self._j * FRAME_SAMPLES / SAMPLE_RATE - FRAME_S  # the start of this frame
        return self._speaking


@dataclass(frozen=True)
class Utterance:
    """Speech from ``start`` to ``end`` (audio seconds: first voiced frame, end of the last), decided at ``at``.

    Attributes:
        stage: one of :data:`STAGES`: ``probe`` and ``quiet`` while more speech may follow, ``final``
            when the utterance is over.
        over: when the command was over as far as the segmenter knows: the end of speech, or the
            key release for push-to-talk (latency is measured from it).
        lo, hi: the span the clip for the recognizer may take its margins from (the key presses for
            push-to-talk; ``hi`` is ``at`` for the VAD).
        pauses: silences longer than the split gap inside the speech, ``(start, end)`` each.
    """

    start: float
    end: float
    at: float
    stage: str
    over: float
    lo: float
    hi: float
    pauses: tuple[tuple[float, float], ...] = ()

    @property
    def duration(self) -> float:
        return self.end - self.start

    @property
    def final(self) -> bool:
        return self.stage == "final"


@dataclass(frozen=True)
class Rejected:
    """Sound from ``start`` to ``end`` not to be decoded, decided at ``at``; ``reason``: one of :data:`REJECTIONS`."""

    reason: str
    start: float
    end: float
    at: float


Decision = Utterance | Rejected


class VadSegmenter:
    """The endpointer of the module docstring. Feed :meth:`step` one VAD decision per frame."""

    def __init__(self, *, onset_s: float = 0.03, probe_s: float = 0.03, quiet_s: float = 0.07,
                 hangover_s: float = 0.3, min_speech_s: float = 0.25, max_speech_s: float = 8.0,
                 split_gap_s: float = 0.16, settled_probe_s: float | None = None,
                 settled_quiet_s: float | None = None, settled_hangover_s: float | None = None) -> None:
        if not 0 < probe_s <= quiet_s < hangover_s:
            raise ValueError("need 0 < probe_s <= quiet_s < hangover_s")
        settled_probe_s = probe_s if settled_probe_s is None else settled_probe_s
        settled_quiet_s = quiet_s if settled_quiet_s is None else settled_quiet_s
        if not 0 < settled_probe_s <= settled_quiet_s <= quiet_s:
            raise ValueError("need 0 < settled_probe_s <= settled_quiet_s <= quiet_s")
        settled_hangover_s = hangover_s if settled_hangover_s is None else settled_hangover_s
        if not settled_hangover_s > quiet_s:
            raise ValueError("need settled_hangover_s > quiet_s")
        if not 0 < min_speech_s < max_speech_s:
            raise ValueError("need 0 < min_speech_s < max_speech_s")
        self.onset = max(1, int(round(onset_s / FRAME_S)))
        self.probe = max(1, int(round(probe_s / FRAME_S)))
        self.quiet = max(self.probe, int(round(quiet_s / FRAME_S)))
        self.hangover = max(self.quiet + 1, int(round(hangover_s / FRAME_S)))
        self.settled_probe = max(1, int(round(settled_probe_s / FRAME_S)))
        self.settled_quiet = max(self.settled_probe, int(round(settled_quiet_s / FRAME_S)))
        self.settled_hangover = max(self.quiet + 1, int(round(settled_hangover_s / FRAME_S)))
        self.min_speech_s, self.max_speech_s, self.split_gap_s = min_speech_s, max_speech_s, split_gap_s
        self._reset()

    def _reset(self) -> None:
        self._state = "idle"  # idle | speech | overlong
        self._run = 0  # voiced frames in a row (idle), silent frames in a row (speech, overlong)
        self._settled = 0  # silent frames in a row that the slower detector calls silent too
        self._offered: set[str] = set()  # the stages offered in this silence
        self._start = self._end = 0.0
        self._pauses: list[tuple[float, float]] = []

    @property
    def in_speech(self) -> bool:
        return self._state != "idle"

    @property
    def speech_start(self) -> float | None:
        """Audio time of the first voiced frame of the utterance in progress (None when idle or overlong):
        where its clip will start, known from the onset on, so its windows can be computed as it goes."""
        return self._start if self._state == "speech" else None

    def accept(self) -> None:
        """The loop took the utterance offered at ``quiet`` as a whole command: it is over."""
        self._reset()

    def step(self, voiced: bool, t: float, settled: bool = False, since: float | None = None) -> list[Decision]:
        """One frame ending at audio time ``t``; returns what it decides (mostly nothing).

        ``settled``: a slower detector, one that no pause inside a word silences (a trained one that
        lags the end of speech), says this silent frame is silent too; after ``settled_probe_s`` and
        ``settled_quiet_s`` of such frames the probe and quiet stages come at once, not waiting for
        ``probe_s`` and ``quiet_s``, and a silence settled all along ends the utterance after
        ``settled_hangover_s``, not ``hangover_s`` (the slower detector loses a voice in loud noise
        for longer than a pause inside a command).
        ``since``: where a faster detector heard this voice begin (the trained one's onset lags); an
        utterance that starts at this frame starts there, if that is at most :data:`MAX_BACKDATE_S` earlier.
        """
        frame_start = t - FRAME_S
        if self._state == "idle":
            if not voiced:
                self._run = 0
                return []
            self._run += 1
            if self._run >= self.onset:
                start = t - self._run * FRAME_S
                if since is not None and start - MAX_BACKDATE_S - 1e-9 <= since < start:
                    start = since
                self._state, self._start, self._end, self._run = "speech", start, t, 0
                self._pauses = []
            return []
        if voiced:
            if self._state == "speech" and self._run * FRAME_S >= self.split_gap_s:
                self._pauses.append((self._end, frame_start))
            self._run, self._settled, self._end = 0, 0, t
            self._offered = set()
            if self._state == "speech" and self._end - self._start > self.max_speech_s:
                self._state = "overlong"
                return [Rejected("too long", self._start, self._end, t)]
            return []
        self._run += 1
        self._settled = self._settled + 1 if settled else 0
        if self._state == "overlong":
            if self._run >= self.hangover:
                self._reset()
            return []
        dur = self._end - self._start
        out: list[Decision] = []
        if dur >= self.min_speech_s:
            for stage, plain, fast in (("probe", self.probe, self.settled_probe), ("quiet", self.quiet,
                                                                                   self.settled_quiet)):
                if stage not in self._offered and (self._run >= plain or self._settled >= fast):
                    self._offered.add(stage)
                    out.append(self._utterance(stage, t))
        # A silence the slower detector hears all along ends the utterance after its own hangover.
        if self._run >= (self.settled_hangover if self._settled == self._run else self.hangover):
            out.append(self._utterance("final", t) if dur >= self.min_speech_s
                       else Rejected("too short", self._start, self._end, t))
            self._reset()
        return out

    def _utterance(self, stage: str, t: float) -> Utterance:
        return Utterance(self._start, self._end, t, stage, self._end, -np.inf, t, tuple(self._pauses))

    def finish(self, t: float) -> list[Decision]:
        """The stream ended at audio time ``t``: an utterance in progress is over."""
        if self._state != "speech":
            self._reset()
            return []
        out: Decision = (self._utterance("final", t) if self._end - self._start >= self.min_speech_s
                         else Rejected("too short", self._start, self._end, t))
        self._reset()
        return [out]


class PushToTalk:
    """Utterances between two key presses (see the module docstring). Feed :meth:`key` and :meth:`step`.

    The key says where the command is; the voice-activity detector only trims the silence around
    it, and only where it can hear the voice: in a quiet room (``vad``'s floor below ``quiet_db``)
    the utterance is cut to its voiced frames, and a press with no voice in it is ``no speech`` (a
    short burst, ``too short``). Over loud machinery, where the detector cannot tell speech from
    noise, the utterance is everything between the presses.

    Args:
        vad: the detector whose decisions :meth:`step` is given (its floor tells a quiet room).
        quiet_db: the floor (dBFS, after pre-emphasis) below which the room counts as quiet.
    """

    def __init__(self, vad: EnergyVad, *, min_speech_s: float = 0.25, max_speech_s: float = 8.0,
                 quiet_db: float = QUIET_FLOOR_DB) -> None:
        if not 0 < min_speech_s < max_speech_s:
            raise ValueError("need 0 < min_speech_s < max_speech_s")
        self.vad, self.quiet_db = vad, float(quiet_db)
        self.min_speech_s, self.max_speech_s = min_speech_s, max_speech_s
        self._presses: deque[float] = deque()
        self._open: float | None = None  # the press that started the utterance being heard
        self._first: float | None = None
        self._last: float | None = None

    @property
    def in_speech(self) -> bool:
        return self._open is not None

    def key(self, t: float) -> None:
        """The key was pressed at audio time ``t``."""
        self._presses.append(float(t))

    def step(self, voiced: bool, t: float, settled: bool = False, since: float | None = None) -> list[Decision]:
        """One frame ending at audio time ``t`` (``settled``, ``since``: as :meth:`VadSegmenter.step`'s; the key
        decides here)."""
        out: list[Decision] = []
        while self._presses and self._presses[0] <= t:
            press = self._presses.popleft()
            if self._open is None:
                self._open, self._first, self._last = press, None, None
            else:
                out.append(self._close(press, t))
        if self._open is not None and voiced and t - FRAME_S >= self._open:
            self._first = t - FRAME_S if self._first is None else self._first
            self._last = t
        return out

    def _close(self, release: float, t: float) -> Decision:
        press, first, last = self._open, self._first, self._last
        self._open = None
        if release - press > self.max_speech_s:
            return Rejected("too long", press, release, t)
        heard = first is not None and last - first >= self.min_speech_s
        if not heard and self.vad.floor_db >= self.quiet_db:  # too loud to tell: the key says it all
            if release - press < self.min_speech_s:
                return Rejected("too short", press, release, t)
            return Utterance(press, release, t, "final", release, press, release)
        if first is None:
            return Rejected("no speech", press, release, t)
        if not heard:
            return Rejected("too short", first, last, t)
        return Utterance(first, min(last, release), t, "final", release, press, release)

    def finish(self, t: float) -> list[Decision]:
        """The stream ended at audio time ``t``: a held key counts as released there."""
        return [self._close(t, t)] if self._open is not None else []
