"""The listening loop: a live stream in, one :class:`Heard` per spoken command out.

    >>> from navir_avsr import Recognizer
    >>> from navir_avsr.live import FileSource, listen
    >>> for out in listen(FileSource("stream.wav", "stream.mp4"), Recognizer.load("av")):
    ...     print(out.to_dict())          # a Heard (a command) or a Notice (what else happened)

Each audio chunk is kept once on the audio clock (:mod:`.timeline`) and cut into 10 ms frames for
the segmenter (:mod:`.segment`); each video frame is lip-cropped once when it arrives
(:mod:`.lips`) and placed on the 25 fps grid of the audio clock by its timestamp (:mod:`.align`).
When the segmenter decides an utterance, its audio and lip crops are cut out by time, with
``pre_roll_s`` / ``post_roll_s`` margins (the recognizer was trained on clips with 0.1-0.35 s of
silence around the speech), and decoded. Nothing is recomputed per command but the recognizer's
own features and network.

What is never done: executing a guess. A :class:`Heard` whose decoder was unsure
(``Recognition.reliable`` False), or whose lips the camera did not see, has ``confirm`` True and
says why (a model with a fusion head, ``Recognizer.fused``, decodes a command whose face was not
seen from its audio head alone, ``use="audio"``, and then needs no confirmation for the lips);
whoever acts on commands must ask the operator first. Sound that is not a command is reported as a
:class:`Notice` and nothing is decoded from it:

========================  =====================================================================
``too short``             speech shorter than a command (a cough, a knock)
``too long``              speech longer than any command, or than two run together
``no speech``             a push-to-talk press with nothing said (quiet room); a silent stream
``not decoded``           the recognizer refused the clip, or the lips it needs were not there
``rejected``              words outside the commands: a model trained on chatter heard them
                          (``Recognition.outside``); the detail names the nearest command
``no face``/``face back`` the face left the picture / came back
``camera lost``/``back``  no frame for ``max_video_gap_s`` (unplugged, stalled) / frames again
``camera frozen``         the same picture for ``max_frozen_s`` (a hung driver): its frames are not
                          read as lips until the picture changes ("camera back")
``microphone silent``     exact digital zeros for ``max_zeros_s`` (muted, a dead input); ``back``
                          when sound returns
``microphone lost``       the audio stopped: the loop ends (nothing can be placed without it)
========================  =====================================================================

Two commands run together are split where the segmenter saw a pause inside the utterance, when
the whole is not a sure sentence and both halves are.

The decoder can be sure and wrong: speech outside the grammar that sounds like a command ("where
is the mouse" read as "lift the mouse"). ``cross_check`` asks more: the same sure sentence from two
cuts of the utterance (``post_roll_s`` and ``probe_s`` of the silence after it); a decode that flips
with 0.17 s of silence is not trusted. The price: fewer commands come out sure, and every answer
waits for the ``hangover_s`` (the figures are in docs/listen.md).

Streaming: with a model whose features stream (``Recognizer.features.streams``) and voice-activity
detection, the recognizer's windows are computed while the operator speaks: from the onset on, each
audio chunk extends a :class:`~navir_avsr.model.streaming.StreamingDecode` of the clip that will be
cut (it starts ``pre_roll_s`` before the onset), and a decode at the end of speech reuses every window
whose input is the clip's own, computing only the last few. The result is the one decoding the cut
clip whole gives. Push-to-talk and models whose features need the whole clip decode at the end.

Latency (``Heard.latency_ms``): from the end of the command (the last voiced frame; the key release
with push-to-talk) to the result, on the host clock: the audio still to arrive after it (the
segmenter's probe silence, the rest of the chunk) plus the time from the arrival of the chunk
that decided it to the result. For a paced source this is what an operator waits; for a file
played as fast as possible it is what the operator would wait if the loop keeps pace.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from navir_avsr.lang.grammar import Command
from navir_avsr.media.spec import MAX_CLIP_SECONDS, SAMPLE_RATE

from .align import FrameGrid
from .lips import CROP_MODES, LipCropper
from .segment import FRAME_SAMPLES, QUIET_FLOOR_DB, EnergyVad, PushToTalk, Rejected, Utterance, VadSegmenter
from .stream import AudioChunk, DeviceBack, DeviceLost, KeyPress, LiveError, Source, VideoFrame
from .timeline import AudioTimeline, LipSlice, LipTimeline
from .vad import VAD_KINDS, LipActivity, SileroVad

__all__ = ["listen", "Heard", "Notice", "ListenSettings", "NOTICES", "MODES"]

#: How commands are found: voice-activity detection, or the push-to-talk key.
MODES: tuple[str, ...] = ("vad", "push-to-talk")
#: The kinds of :class:`Notice` (see the module docstring).
NOTICES: tuple[str, ...] = ("too short", "too long", "no speech", "not decoded", "rejected", "no face", "face back",
                            "camera lost", "camera back", "camera frozen", "microphone silent", "microphone back",
                            "microphone lost")


@dataclass(frozen=True)
class ListenSettings:
    """The loop's settings; the segmenter's are documented in :mod:`navir_avsr.live.segment`.

    Attributes:
        mode: one of :data:`MODES`.
        vad: the acoustic voice-activity detector of ``vad`` mode, one of
            :data:`~navir_avsr.live.vad.VAD_KINDS`: ``silero`` (a trained network; in a quiet room,
            the energy floor below :data:`~navir_avsr.live.segment.QUIET_FLOOR_DB`, the energy
            detector must hear the speech too, and gives its start and end) or ``energy`` alone.
        lips_gate: with a model that reads lips and a face in the picture, a frame is speech only
            while the mouth moves (:class:`~navir_avsr.live.vad.LipActivity`): talk around the
            operator is not theirs. Off by default: it can cut into a command whose mouth the
            measure misses (docs/listen.md has the figures).
        crop: how video frames are read, one of :data:`~navir_avsr.live.lips.CROP_MODES`.
        pre_roll_s, post_roll_s: silence kept before and after the speech in the recognizer's clip.
        probe_s, quiet_s, settled_probe_s, settled_quiet_s, settled_hangover_s: the segmenter's
            (:class:`~navir_avsr.live.segment.VadSegmenter`); the settled ones count the silence the
            trained detector hears alone, in a loud room (it lags the end of speech by about 80 ms, no
            pause inside a word silences it, and at -10 dB it loses a voice for up to 0.5 s inside a
            command; docs/listen.md).
        min_face_share: a command whose lip crops followed a detected face in less than this share
            of its frames needs confirmation.
        min_seen_share: a command with camera frames for less than this share of its instants is
            not decoded by a model that needs lips.
        max_video_gap_s: no camera frame for this long (on the audio clock) is a lost camera.
        max_frozen_s: the same picture for this long is a frozen camera.
        max_zeros_s: exact zeros from the microphone for this long are a silent microphone.
        max_splits: pauses tried (longest first) when splitting two commands run together.
        cross_check: a command is sure only if it also decodes, sure and the same, from a second cut
            with just ``probe_s`` of the silence after it (module docstring); no early "quiet" answer.
        horizon_s: how much of the past the loop keeps.
        max_seconds: stop once the audio clock reaches this (None: at the end of the stream).
    """

    mode: str = "vad"
    vad: str = "silero"
    lips_gate: bool = False
    crop: str = "auto"
    pre_roll_s: float = 0.2
    post_roll_s: float = 0.2
    onset_s: float = 0.03
    probe_s: float = 0.03
    quiet_s: float = 0.07
    settled_probe_s: float = 0.01
    settled_quiet_s: float = 0.02
    settled_hangover_s: float = 0.6
    hangover_s: float = 0.3
    min_speech_s: float = 0.25
    max_speech_s: float = 8.0
    split_gap_s: float = 0.16
    min_face_share: float = 0.5
    min_seen_share: float = 0.5
    max_video_gap_s: float = 0.5
    max_frozen_s: float = 2.0
    max_zeros_s: float = 1.0
    max_splits: int = 3
    cross_check: bool = False
    horizon_s: float = 30.0
    max_seconds: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.vad not in VAD_KINDS:
            raise ValueError(f"vad must be one of {VAD_KINDS}, got {self.vad!r}")
        if self.crop not in CROP_MODES:
            raise ValueError(f"crop must be one of {CROP_MODES}, got {self.crop!r}")
        if self.pre_roll_s < 0 or self.post_roll_s < 0:
            raise ValueError("pre_roll_s and post_roll_s must be >= 0")
        if self.max_seconds is not None and not self.max_seconds > 0:
            raise ValueError(f"max_seconds must be positive, got {self.max_seconds}")
        if self.horizon_s < self.max_speech_s + self.pre_roll_s + 2 * self.hangover_s:
            raise ValueError("horizon_s must hold the longest utterance with its margins")


@dataclass(frozen=True)
class Heard:
    """One decoded command.

    Attributes:
        sentence, command, score: the recognizer's (:class:`~navir_avsr.model.recognizer.Recognition`).
        reliable: the recognizer's own verdict (the beam completed the sentence and the greedy
            reading agrees).
        confirm: True when the command must not be executed without the operator's confirmation:
            the decoder was unsure, or the lips were not seen; ``why`` says which.
        latency_ms: end of the command to this result (module docstring).
        t_start, t_end: the speech on the audio clock, seconds.
        lips: share of the command's lip frames that followed a detected face (None without video).
        recognition: the full :class:`~navir_avsr.model.recognizer.Recognition`.
    """

    sentence: str
    command: Command | None
    score: float
    reliable: bool
    confirm: bool
    why: tuple[str, ...]
    latency_ms: float
    t_start: float
    t_end: float
    lips: float | None
    recognition: Any

    def to_dict(self) -> dict:
        """The JSON line ``navir listen`` prints (a score that is not finite, no sentence reached, is null)."""
        return {"sentence": self.sentence, "command": None if self.command is None else self.command.to_dict(),
                "score": round(self.score, 3) if math.isfinite(self.score) else None,
                "reliable": self.reliable, "confirm": self.confirm,
                "why": list(self.why), "latency_ms": round(self.latency_ms, 1), "t_start": round(self.t_start, 3),
                "t_end": round(self.t_end, 3), "lips": None if self.lips is None else round(self.lips, 3)}


@dataclass(frozen=True)
class Notice:
    """Something heard or seen that is not a command: ``event`` is one of :data:`NOTICES`, at audio time ``t``."""

    event: str
    t: float
    detail: str = ""

    def to_dict(self) -> dict:
        return {"event": self.event, "t": round(self.t, 3), "detail": self.detail}


@dataclass
class _Cut:
    """A decoded clip: the recognition (or why there is none) and the lips it had."""

    recognition: Any
    lips: LipSlice | None
    error: str = ""
    doubt: str = ""  # why a cross-check doubts a decode the decoder was sure of
    heard_only: bool = False  # a fusion model read its audio head alone: the lips were not there to read


class _Loop:
    def __init__(self, source: Source, recognizer: Any, settings: ListenSettings, clock: Callable[[], float],
                 cropper: LipCropper | None) -> None:
        self.source, self.rec, self.s, self.clock = source, recognizer, settings, clock
        from navir_avsr.model.recognizer import RecognitionError

        # Imported here, not at the first command, whose latency would pay for it.
        self.refused = RecognitionError
        self.use_video = bool(recognizer.needs_video)
        self.use_audio = bool(recognizer.needs_audio)
        if self.use_video and not source.has_video:
            raise LiveError(f"the {recognizer.name!r} model ({recognizer.modality}) reads lips, and {source.name} has "
                            f"no video: give a camera or a video, or use an audio model")
        self.audio = AudioTimeline(settings.horizon_s)
        self.lips = LipTimeline(settings.horizon_s)
        self.grid = FrameGrid()
        self.cropper = cropper or LipCropper(settings.crop)
        self.energy = EnergyVad()
        self.vad = SileroVad() if settings.mode == "vad" and settings.vad == "silero" else self.energy
        self.lip_motion = LipActivity(self.lips.fps) if self.use_video and settings.lips_gate else None
        if settings.mode == "vad":
            self.seg: VadSegmenter | PushToTalk = VadSegmenter(
                onset_s=settings.onset_s, probe_s=settings.probe_s, quiet_s=settings.quiet_s,
                settled_probe_s=settings.settled_probe_s, settled_quiet_s=settings.settled_quiet_s,
                settled_hangover_s=settings.settled_hangover_s,
                hangover_s=settings.hangover_s,
                min_speech_s=settings.min_speech_s, max_speech_s=settings.max_speech_s,
                split_gap_s=settings.split_gap_s)
        else:
            self.seg = PushToTalk(self.energy, min_speech_s=settings.min_speech_s, max_speech_s=settings.max_speech_s)
        self.pending = np.zeros(0, np.float32)  # samples not yet making a whole VAD frame
        self.frames_done = 0
        self.after = 0.0  # end of the last command's speech: the next clip's margin starts no earlier
        self.camera_down = False
        self.face_down = False
        self.last_image: np.ndarray | None = None
        self.last_t = 0.0  # the instant of the last frame read
        self.frozen_since: float | None = None  # the instant of the first frame of an unchanged picture
        self.zeros_s = 0.0  # exact zeros from the microphone, in a row
        self.mic_silent = False
        self.heard = False  # any speech or sound at all (for the "no speech" of a silent stream)
        self.chunk: AudioChunk | None = None
        self.held: tuple[Utterance, _Cut, float] | None = None  # a sure probe, its cut, its latency when decoded
        features = getattr(recognizer, "features", None)
        self.streams = (settings.mode == "vad" and bool(getattr(features, "streams", False))
                        and callable(getattr(recognizer, "run_part", None)))
        self.fused = bool(getattr(recognizer, "fused", False))  # a fusion head: its audio head reads alone
        self.stream: Any = None  # the StreamingDecode of the utterance in progress
        self.stream_t0: float | None = None  # the instant its clip starts

    # -- the stream ------------------------------------------------------------------------
    def run(self) -> Iterator[Heard | Notice]:
        for item in self.source:
            if isinstance(item, AudioChunk):
                yield from self._audio(item)
                if self.s.max_seconds is not None and self.audio.end >= self.s.max_seconds:
                    break
            elif isinstance(item, VideoFrame):
                yield from self._frame(item)
            elif isinstance(item, KeyPress):
                if isinstance(self.seg, PushToTalk):
                    self.seg.key(item.t)
            elif isinstance(item, DeviceLost):
                if item.device == "microphone":
                    yield Notice("microphone lost", item.t, item.detail + "; stopped")
                    return
                if self.use_video and not self.camera_down:
                    self.camera_down = True
                    yield Notice("camera lost", item.t, item.detail)
            elif isinstance(item, DeviceBack):
                pass  # "camera back" is said by the first frame that arrives
        if self.chunk is not None:
            for d in self.seg.finish(self.audio.end):
                yield from self._decide(d)
        if not self.heard:
            yield Notice("no speech", self.audio.end,
                         f"nothing was said in {self.audio.end:.1f} s of {self.source.name}")

    def _audio(self, chunk: AudioChunk) -> Iterator[Heard | Notice]:
        self.chunk = chunk
        if chunk.samples.size and not np.any(chunk.samples):
            self.zeros_s += chunk.samples.size / SAMPLE_RATE
            if self.zeros_s >= self.s.max_zeros_s and not self.mic_silent:
                self.mic_silent = True
                yield Notice("microphone silent", chunk.t, f"the microphone has given exact zeros for "
                                                           f"{self.zeros_s:.1f} s: muted, or a dead input")
        elif chunk.samples.size:
            self.zeros_s = 0.0
            if self.mic_silent:
                self.mic_silent = False
                yield Notice("microphone back", chunk.t)
        self.audio.append(chunk.samples)
        x = np.concatenate([self.pending, chunk.samples]) if self.pending.size else chunk.samples
        n = len(x) // FRAME_SAMPLES
        for i in range(n):
            self.frames_done += 1
            t = self.frames_done * FRAME_SAMPLES / SAMPLE_RATE
            frame = x[i * FRAME_SAMPLES:(i + 1) * FRAME_SAMPLES]
            voiced = self.vad(frame)
            settled, since = False, None
            if self.vad is not self.energy:
                # Both must hear speech in a quiet room, where the energy detector hears it to the frame: its
                # start (the trained one's onset lags by about 50 ms) and its end, some 70 ms before the
                # trained one lets go of it. In a loud room only the trained detector can tell, and its
                # silence is settled: no pause inside a word reaches it.
                heard = self.energy(frame)
                if self.energy.floor_db <= QUIET_FLOOR_DB:
                    voiced, since = voiced and heard, self.energy.onset_s
                else:
                    settled = not voiced
            if voiced and self._lips_watched(t):
                voiced = self.lip_motion.moving(t)
            for d in self.seg.step(voiced, t, settled, since):
                yield from self._decide(d)
        self.pending = x[n * FRAME_SAMPLES:].copy()
        if self.streams:
            self._stream_windows()
        if self.use_video and not self.camera_down:
            seen = self.lips.last_seen
            if self.audio.end - (0.0 if seen is None else seen) > self.s.max_video_gap_s:
                self.camera_down = True
                yield Notice("camera lost", self.audio.end,
                             f"no camera frame for more than {self.s.max_video_gap_s:g} s")

    def _lips_watched(self, t: float) -> bool:
        """Whether the lips can gate the voice at audio time ``t``: the gate is on, the camera gives
        frames of a face, and they keep up with the audio."""
        if self.lip_motion is None or self.camera_down or self.face_down or self.s.mode != "vad":
            return False
        seen = self.lips.last_seen
        return seen is not None and t - seen <= self.s.max_video_gap_s

    def _frame(self, frame: VideoFrame) -> Iterator[Notice]:
        if not self.use_video:
            return
        last, self.last_image = self.last_image, frame.image.copy()
        if last is not None and last.shape == frame.image.shape and np.array_equal(last, frame.image):
            self.frozen_since = self.frozen_since if self.frozen_since is not None else self.last_t
            if frame.t - self.frozen_since >= self.s.max_frozen_s:
                if not self.camera_down:  # the picture is not read as lips; "camera back" when it changes
                    self.camera_down = True
                    yield Notice("camera frozen", frame.t, f"the picture has not changed for "
                                                           f"{frame.t - self.frozen_since:.1f} s: its lips are "
                                                           f"not read until it does")
                return
        else:
            self.frozen_since = None
        self.last_t = frame.t
        crop, face = self.cropper(frame.image)
        for k, got in self.grid.push(frame.t, (crop, face)):
            self.lips.put(k, None if got is None else got[0], got is not None and got[1])
            if self.lip_motion is not None:
                self.lip_motion.put(k, got[0] if got is not None and got[1] else None)
        if self.camera_down:
            self.camera_down = False
            yield Notice("camera back", frame.t)
        if not face and not self.face_down:
            self.face_down = True
            yield Notice("no face", frame.t, "the face is not in the picture: lips cannot be read")
        elif face and self.face_down:
            self.face_down = False
            yield Notice("face back", frame.t)

    # -- decisions -------------------------------------------------------------------------
    def _decide(self, d: Utterance | Rejected) -> Iterator[Heard | Notice]:
        self.heard = self.heard or not (isinstance(d, Rejected) and d.reason == "no speech")
        if isinstance(d, Rejected):
            detail = {"too short": f"{d.end - d.start:.2f} s of sound, shorter than a command: not decoded",
                      "too long": f"speech for more than {self.s.max_speech_s:g} s: not a command; nothing is "
                                  f"decoded until the next pause",
                      "no speech": "nothing was said between the key presses"}[d.reason]
            yield Notice(d.reason, d.start, detail)
            return
        if d.stage != "final" and self.s.cross_check:
            return  # only a final utterance can be cut twice
        if d.stage == "probe":  # decoded now, taken at "quiet" if it is a sure, whole sentence
            cut = self._decode(d.start, d.end, d.lo, d.at)
            self.held = (d, cut, self._latency(d)) if cut.recognition is not None and self._sure(cut) else None
            return
        if d.stage == "quiet":
            held, self.held = self.held, None
            if held is not None and held[0].end == d.end:  # no speech since the probe
                self.seg.accept()
                yield self._heard(held[1], held[0], held[2])
            return
        self.held = None
        whole = self._checked(d.start, d.end, d.lo, d.hi) if d.duration <= MAX_CLIP_SECONDS else None
        if whole is not None and whole.recognition is not None and self._sure(whole):
            yield self._heard(whole, d)
            return
        split = self._split(d)
        if split is not None:
            yield from split
            return
        if whole is not None and whole.recognition is not None and whole.recognition.outside:
            r = whole.recognition
            yield Notice("rejected", d.start, f"{d.duration:.2f} s of speech with words outside the commands "
                                              f"(heard {r.greedy!r}; the nearest command, {r.sentence!r}, is not "
                                              f"taken)")
        elif whole is not None and whole.recognition is not None:
            yield self._heard(whole, d)
        elif whole is None:
            yield Notice("too long", d.start, f"{d.duration:.1f} s of speech, longer than a command "
                                              f"({MAX_CLIP_SECONDS:g} s), with no pause that splits it into two: "
                                              f"not decoded")
        else:
            yield Notice("not decoded", d.start, whole.error)

    def _split(self, d: Utterance) -> list[Heard] | None:
        """Two sure commands from one utterance cut at one of its pauses, or None."""
        for ps, pe in sorted(d.pauses, key=lambda p: p[0] - p[1])[:self.s.max_splits]:
            if ps - d.start < self.s.min_speech_s or d.end - pe < self.s.min_speech_s:
                continue
            if max(ps - d.start, d.end - pe) > MAX_CLIP_SECONDS:
                continue
            mid = 0.5 * (ps + pe)
            first = self._checked(d.start, ps, d.lo, mid)
            if first.recognition is None or not self._sure(first):
                continue
            second = self._checked(pe, d.end, mid, d.hi)
            if second.recognition is None or not self._sure(second):
                continue
            return [self._heard(first, Utterance(d.start, ps, d.at, True, ps, d.lo, mid)),
                    self._heard(second, Utterance(pe, d.end, d.at, True, d.over, mid, d.hi))]
        return None

    def _clip_start(self, start: float, lo: float) -> float:
        """Where the clip of speech starting at ``start`` starts: ``pre_roll_s`` before it, on a video frame's
        instant (so that its first lip frame and first sample are the same moment, as the features pair
        them), and not before ``lo``, the last command's speech or the audio kept."""
        earliest = max(lo, self.after, self.audio.first)
        fps = self.lips.fps
        t0 = math.floor(max(start - self.s.pre_roll_s, earliest) * fps + 1e-9) / fps
        if t0 < earliest - 1e-9:
            t0 = math.ceil(earliest * fps - 1e-9) / fps
        return t0

    def _stream_windows(self) -> None:
        """Extend the utterance in progress's :class:`StreamingDecode` with what has arrived (module docstring)."""
        start = self.seg.speech_start
        if start is None:
            self.stream = self.stream_t0 = None
            return
        t0 = self._clip_start(start, -math.inf)
        if self.stream is None or self.stream_t0 != t0:
            from navir_avsr.model.streaming import StreamingDecode

            self.stream, self.stream_t0 = StreamingDecode(self.rec), t0
        t1 = self.audio.end
        lips = self.lips.slice(t0, min(t1, self.lips.end)) if self.use_video else None
        if self.use_video and (lips is None or lips.frames is None):
            return
        try:
            self.stream.update(self.audio.slice(t0, t1) if self.use_audio else None,
                               None if lips is None else lips.frames)
        except self.refused:
            self.stream = self.stream_t0 = None  # decoded whole at the end instead

    def _decode(self, start: float, end: float, lo: float, hi: float) -> _Cut:
        t0 = self._clip_start(start, lo)
        t1 = min(end + self.s.post_roll_s, hi, self.audio.end)
        audio = self.audio.slice(t0, t1) if self.use_audio else None
        lips = None
        use = None
        if self.use_video:
            lips = self.lips.slice(t0, t1)
            unseen = lips.frames is None or lips.seen < self.s.min_seen_share
            if self.fused and (unseen or lips.face < self.s.min_face_share):
                use = "audio"  # no face to read: the fusion model's audio head alone decides
                if lips.frames is None:  # the video encoder still runs; its output is not read
                    n = max(int(round((t1 - t0) * self.lips.fps)), 1)
                    lips = LipSlice(np.full((n, *self.rec.features.frame_size), 128, np.uint8), lips.seen, lips.face)
            elif unseen:
                return _Cut(None, lips, f"the camera delivered lips for {100 * lips.seen:.0f} % of this command; "
                                        f"the {self.rec.name!r} model needs them")
        frames = None if lips is None else lips.frames
        try:
            if self.stream is not None and self.stream_t0 == t0:
                r = self.stream.decode(audio, frames, use)  # the windows computed while it was spoken, and the rest
            elif use is not None:
                r = self.rec.recognize(audio, SAMPLE_RATE, frames, use=use)
            else:
                r = self.rec.recognize(audio, SAMPLE_RATE, frames)
        except self.refused as exc:
            return _Cut(None, lips, f"the recognizer refused it: {exc}")
        return _Cut(r, lips, heard_only=use == "audio")

    def _checked(self, start: float, end: float, lo: float, hi: float) -> _Cut:
        """:meth:`_decode`, and with ``cross_check`` a second decode with only ``probe_s`` of the silence after
        the speech: a sentence the decoder is sure of must come out of both."""
        cut = self._decode(start, end, lo, hi)
        if not self.s.cross_check or cut.recognition is None or not self._sure(cut):
            return cut
        short = self._decode(start, end, lo, min(hi, end + self.s.probe_s))
        r, q = cut.recognition, short.recognition
        if q is None or not q.reliable or q.sentence != r.sentence:
            read = "nothing" if q is None else f"{q.sentence!r}{'' if q.reliable else ' (unsure)'}"
            cut.doubt = (f"the cross-check disagrees: {self.s.probe_s:g} s of the silence after the speech gives "
                         f"{read}")
        return cut

    def _sure(self, cut: _Cut) -> bool:
        r = cut.recognition
        return bool(r.reliable) and not r.outside and not self._lip_doubt(cut) and not cut.doubt

    def _lip_doubt(self, cut: _Cut) -> str:
        if cut.lips is None or cut.heard_only or cut.lips.face >= self.s.min_face_share:
            return ""
        return f"the face was seen in {100 * cut.lips.face:.0f} % of the command's frames"

    def _latency(self, d: Utterance) -> float:
        """Seconds from the end of ``d`` to now, were it printed now (module docstring)."""
        return (self.chunk.end - d.over) + (self.clock() - self.chunk.host)

    def _heard(self, cut: _Cut, d: Utterance, ready: float = 0.0) -> Heard:
        """The result of ``cut``; ``ready``: the latency at which it was decoded, if earlier (a probe)."""
        r = cut.recognition
        why = []
        if r.fallback:
            why.append(f"the decoder is unsure: no hypothesis completed a sentence ({r.fallback})")
        elif not r.reliable:
            why.append(f"the decoder is unsure: its greedy reading is {r.greedy!r}")
        if self._lip_doubt(cut):
            why.append(self._lip_doubt(cut))
        if cut.doubt:
            why.append(cut.doubt)
        self.after = max(self.after, d.end)
        # A probe decoded slower than the silence up to "quiet" arrived is printed when its decode ended.
        latency = max(self._latency(d), ready)
        return Heard(r.sentence, r.command, float(r.score), bool(r.reliable), bool(why), tuple(why), 1000.0 * latency,
                     d.start, d.end, None if cut.lips is None else cut.lips.face, r)


def listen(source: Source, recognizer: Any, settings: ListenSettings = ListenSettings(), *,
           clock: Callable[[], float] = time.monotonic, cropper: LipCropper | None = None) -> Iterator[Heard | Notice]:
    """Hear ``source`` with ``recognizer``: yields a :class:`Heard` per command and a :class:`Notice` per event.

    The source is iterated to its end (or until the microphone is lost) and closed when the
    iterator is closed or exhausted.

    Args:
        source: a :class:`~navir_avsr.live.stream.Source` (:class:`~navir_avsr.live.playback.FileSource`,
            :class:`~navir_avsr.live.capture.DeviceSource`).
        recognizer: a :class:`navir_avsr.Recognizer` (anything with ``recognize``, ``needs_audio``,
            ``needs_video``, ``name`` and ``modality``).
        clock: the host clock latency is measured on (the sources' ``host`` stamps use it).
        cropper: the lip cropper (default ``LipCropper(settings.crop)``).

    Raises:
        LiveError: the model reads lips and the source has no video.
    """
    try:
        loop = _Loop(source, recognizer, settings, clock, cropper)
    except BaseException:
        source.close()
        raise
    return _closing(loop.run(), source)


def _closing(items: Iterator[Heard | Notice], source: Source) -> Iterator[Heard | Notice]:
    try:
        yield from items
    finally:
        source.close()
