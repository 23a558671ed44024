"""``navir corpus record``: a guided session that records commands from a webcam and a microphone.

Each prompt is a sentence of the grammar (a seeded sample, the same for the same
seed and count).  For each, the speaker presses Enter and speaks; the microphone
(``sounddevice``, PortAudio: ``pip install "navir[record]"``) and the camera
(``cv2.VideoCapture``) run together for ``seconds``, and the session writes,
in the layout :mod:`navir_avsr.data.importer` reads::

    OUT/<speaker>/<speaker>-<NNN>.wav   the microphone, at its own rate
    OUT/<speaker>/<speaker>-<NNN>.mp4   the camera (whole face; import crops the lips)
    OUT/<speaker>/<speaker>-<NNN>.txt   the sentence prompted

Each file is written under a temporary name and renamed, the ``.txt`` last, so an
interrupted session leaves no clip with a transcript and half its media; run the
same command again and it goes on from the first prompt without a ``.txt``.

Timing: the audio is the clock.  Camera frames are read until the microphone has
delivered ``seconds`` of samples, and the video's frame rate is the frames read
divided by that duration, so audio and video cover the same time whatever rate the
camera really runs at (webcams often deliver fewer frames than they announce).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from navir_avsr.errors import NavirError
from navir_avsr.lang.grammar import NAVIR, Grammar
from navir_avsr.media.clip import atomic_write
from navir_avsr.media.spec import SAMPLE_RATE

__all__ = ["RecordingError", "Microphone", "Camera", "prompts", "capture", "record_session", "open_devices",
           "import_sounddevice"]


class RecordingError(NavirError, RuntimeError):
    """No camera or microphone, a device that fails mid-recording, or no PortAudio / sounddevice."""


def import_sounddevice() -> Any:
    """The ``sounddevice`` module, imported on first use (it loads PortAudio).

    Raises:
        RecordingError: sounddevice or the PortAudio library is not installed, saying what to install.
    """
    try:
        import sounddevice
    except ImportError as exc:
        raise RecordingError('recording needs sounddevice: pip install "navir[record]" '
                             f"(and the PortAudio library, e.g. apt-get install libportaudio2): {exc}") from None
    except OSError as exc:  # sounddevice raises OSError when it cannot load libportaudio
        raise RecordingError(f"sounddevice cannot load PortAudio ({exc}): install it, e.g. "
                             f"apt-get install libportaudio2 or brew install portaudio") from None
    return sounddevice


def prompts(grammar: Grammar = NAVIR, count: int = 20, seed: int = 0) -> list[str]:
    """``count`` distinct sentences of ``grammar`` in a seeded order (all of them if it has fewer)."""
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    n = len(grammar)
    idx = np.random.default_rng([seed, 0x9EC]).permutation(n)[:min(count, n)]
    sentences = grammar.sentences
    return [sentences[int(i)] for i in idx]


class Microphone:
    """One mono input stream, recording in the background through a callback.

    Args:
        sample_rate: requested rate in Hz.
        device: sounddevice's device (index or name substring; None: the default input).
        sounddevice: the module (tests pass a fake; default :func:`import_sounddevice`).

    Raises:
        RecordingError: no input device, or PortAudio refuses the settings.
    """

    def __init__(self, sample_rate: int = SAMPLE_RATE, device: int | str | None = None, *,
                 sounddevice: Any = None) -> None:
        sd = sounddevice or import_sounddevice()
        self.sample_rate = int(sample_rate)
        self._lock = threading.Lock()
        self._blocks: list[np.ndarray] = []
        self._recording = False
        self.overflows = 0
        try:
            sd.check_input_settings(device=device, channels=1, dtype="float32", samplerate=self.sample_rate)
            self.stream = sd.InputStream(samplerate=self.sample_rate, channels=1, dtype="float32", device=device,
                                         callback=self._callback)
        except (sd.PortAudioError, ValueError) as exc:
            raise RecordingError(f"no usable microphone (device {device if device is not None else 'default'}, "
                                 f"{self.sample_rate} Hz mono): {exc}") from None
        self.stream.start()

    def _callback(self, indata: np.ndarray, frames: int, time_info: Any, status: Any) -> None:
        # PortAudio's thread; indata is a buffer it reuses, so it is copied.
        if status:
            self.overflows += 1
        with self._lock:
            if self._recording:
                self._blocks.append(indata[:, 0].copy())

    def begin(self) -> None:
        """Start keeping samples (what came before is dropped)."""
        with self._lock:
            self._blocks, self._recording = [], True

    def samples(self) -> int:
        """Samples kept since :meth:`begin`."""
        with self._lock:
            return sum(len(b) for b in self._blocks)

    def end(self) -> np.ndarray:
        """Stop keeping samples; returns them (float32 mono)."""
        with self._lock:
            self._recording = False
            blocks, self._blocks = self._blocks, []
        return np.concatenate(blocks).astype(np.float32) if blocks else np.zeros(0, np.float32)

    def close(self) -> None:
        self.stream.stop()
        self.stream.close()


class Camera:
    """A ``cv2.VideoCapture`` that is open and delivers frames.

    Args:
        index: camera index (0: the first) or a device path / URL.
        capture: the VideoCapture class (tests pass a fake).

    Raises:
        RecordingError: the camera does not open or gives no first frame.
    """

    def __init__(self, index: int | str = 0, *, capture: Callable[[Any], Any] | None = None) -> None:
        if capture is None:
            import cv2

            capture = cv2.VideoCapture
        self.index = index
        self.cap = capture(index)
        if not self.cap.isOpened():
            raise RecordingError(f"no camera at {index!r} (cv2.VideoCapture({index!r}) did not open); "
                                 f"give --camera N for another one, or --no-camera to record audio only")
        self.read()  # a camera that opens but gives nothing fails here, not mid-session

    def read(self) -> np.ndarray:
        """One BGR frame (H, W, 3) uint8.

        Raises:
            RecordingError: the camera gave no frame.
        """
        ok, frame = self.cap.read()
        if not ok or frame is None:
            raise RecordingError(f"camera {self.index!r} stopped delivering frames")
        return frame

    def close(self) -> None:
        self.cap.release()


def capture(microphone: Microphone, camera: Camera | None, seconds: float,
            timeout_s: float | None = None) -> tuple[np.ndarray, np.ndarray | None, float | None]:
    """Record ``seconds`` of audio and, with a camera, the frames read meanwhile.

    Returns:
        audio (exactly ``seconds`` at the microphone's rate), BGR frames (T, H, W, 3) or None,
        and their frame rate (frames / seconds) or None.

    Raises:
        RecordingError: the microphone delivers too little within ``timeout_s`` (default
            ``seconds + 5``), or the camera fails.
    """
    need = int(round(seconds * microphone.sample_rate))
    deadline = time.monotonic() + (seconds + 5.0 if timeout_s is None else timeout_s)
    frames: list[np.ndarray] = []
    microphone.begin()
    try:
        while microphone.samples() < need:
            if time.monotonic() > deadline:
                raise RecordingError(f"the microphone delivered {microphone.samples()} of {need} samples in time")
            if camera is not None:
                frames.append(camera.read())  # blocks for one frame period
            else:
                time.sleep(0.01)
    finally:
        audio = microphone.end()
    audio = audio[:need]
    if camera is None:
        return audio, None, None
    if not frames:
        raise RecordingError("the camera delivered no frame while recording")
    return audio, np.stack(frames), len(frames) / seconds


def open_devices(*, camera: int | str | None = 0, device: int | str | None = None, sample_rate: int = SAMPLE_RATE,
                 sounddevice: Any = None, capture_class: Callable[[Any], Any] | None = None
                 ) -> tuple[Microphone, Camera | None]:
    """The microphone and (``camera`` not None) the camera, both checked before the session starts.

    Raises:
        RecordingError: see :class:`Microphone` and :class:`Camera`.
    """
    mic = Microphone(sample_rate, device, sounddevice=sounddevice)
    try:
        cam = None if camera is None else Camera(camera, capture=capture_class)
    except BaseException:
        mic.close()
        raise
    return mic, cam


def record_session(out: str | Path, sentences: Sequence[str], *, speaker: str, microphone: Microphone,
                   camera: Camera | None, seconds: float = 3.0, ask: Callable[[str], str] | None = None,
                   say: Callable[[str], None] = print) -> dict[str, Any]:
    """Prompt each sentence, record it, write it (see the module docstring); returns a summary.

    At each prompt: Enter records, ``s`` skips the sentence, ``q`` ends the session.
    Sentences already recorded (their ``.txt`` exists) are not prompted again.
    """
    from navir_avsr.media.io import write_video, write_wav

    from .folder import clip_id_for, safe_name

    if seconds <= 0:
        raise ValueError(f"seconds must be positive, got {seconds}")
    ask = ask or input  # looked up now, so a replaced builtins.input is used
    folder = Path(out) / safe_name(speaker)
    folder.mkdir(parents=True, exist_ok=True)
    recorded, skipped, done_before = [], [], 0
    for i, sentence in enumerate(sentences):
        stem = clip_id_for(speaker, f"{i:03d}")
        paths = {ext: folder / f"{stem}.{ext}" for ext in ("wav", "mp4", "txt")}
        if paths["txt"].is_file():
            done_before += 1
            continue
        say(f'[{i + 1}/{len(sentences)}] Say: "{sentence}"')
        answer = ask(f"  Enter: record {seconds:g} s, s: skip, q: quit > ").strip().lower()
        if answer == "q":
            break
        if answer == "s":
            skipped.append(sentence)
            continue
        say("  recording...")
        audio, frames, fps = capture(microphone, camera, seconds)
        atomic_write(paths["wav"], lambda p: write_wav(p, audio, microphone.sample_rate))
        if frames is not None:
            atomic_write(paths["mp4"], lambda p: write_video(p, np.ascontiguousarray(frames[..., ::-1]), fps))
        atomic_write(paths["txt"], lambda p: Path(p).write_text(sentence + "\n"))  # last: the clip is complete
        peak = float(np.max(np.abs(audio))) if audio.size else 0.0
        say(f"  saved {stem} (peak {peak:.2f}{f', video {fps:.1f} fps' if fps else ''})")
        recorded.append(stem)
    return {"out": str(folder), "recorded": len(recorded), "skipped": len(skipped), "already_recorded": done_before,
            "prompts": len(sentences), "overflows": microphone.overflows}
