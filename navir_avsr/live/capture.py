"""The microphone and the webcam as one live stream (sounddevice / PortAudio, and OpenCV).

The microphone is the clock (:mod:`navir_avsr.live.stream`): it runs a PortAudio callback stream
of ``block_s`` blocks at 16 kHz (or at the device's own rate, resampled on the fly, when it
refuses 16 kHz), and each block's host arrival time feeds a
:class:`~navir_avsr.live.align.ClockMap`, through which camera frames and key presses, stamped
with the host time they arrived, are placed on the audio clock. Frames that come before the
first audio block have no place yet and are dropped.

The camera (:class:`navir_avsr.data.record.Camera`, a checked ``cv2.VideoCapture``) is read in its
own thread. When it stops delivering (unplugged), the stream says so
(:class:`~navir_avsr.live.stream.DeviceLost`) and the thread tries to open it again every
``reopen_s``; when it delivers again, :class:`~navir_avsr.live.stream.DeviceBack`. A microphone that
delivers nothing for ``mic_timeout_s`` ends the stream with ``DeviceLost("microphone")``: without
the audio clock nothing can be placed, so the listener stops safely.

Devices missing at the start raise :class:`~navir_avsr.data.record.RecordingError` saying what is
missing and what to install (:func:`~navir_avsr.data.record.import_sounddevice`).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, TextIO

import numpy as np

from navir_avsr.data.record import Camera, RecordingError, import_sounddevice
from navir_avsr.media.spec import SAMPLE_RATE

from .align import ClockMap
from .keys import KeyReader
from .segment import FRAME_S
from .stream import AudioChunk, DeviceBack, DeviceLost, Item, KeyPress, VideoFrame

__all__ = ["DeviceSource"]


class DeviceSource:
    """The microphone, the camera (optional) and the push-to-talk key (optional) as one stream.

    Args:
        device: the microphone: a sounddevice index or name (None: the system's default input).
        camera: the camera index or device path (None: no camera, audio-only models).
        keys: a text stream whose lines are push-to-talk presses (``sys.stdin``).
        block_s: the microphone's block length.
        video_delay_s: how long after capture a frame reaches the program (a webcam's pipeline,
            typically tens of milliseconds); subtracted from its arrival time.
        reopen_s: how often a lost camera is tried again.
        mic_timeout_s: silence from the microphone callback for this long ends the stream.
        sounddevice, capture_class: the sounddevice module and the VideoCapture class (tests pass fakes).
        clock: the host clock.

    Raises:
        RecordingError: no sounddevice / PortAudio, no usable microphone, or a camera that does not open.
    """

    def __init__(self, *, device: int | str | None = None, camera: int | str | None = 0, keys: TextIO | None = None,
                 block_s: float = FRAME_S, video_delay_s: float = 0.0, reopen_s: float = 2.0,
                 mic_timeout_s: float = 2.0, sounddevice: Any = None,
                 capture_class: Callable[[Any], Any] | None = None, clock: Callable[[], float] = time.monotonic
                 ) -> None:
        try:
            sd = sounddevice or import_sounddevice()
        except RecordingError as exc:
            raise RecordingError(f"no microphone found: {exc}") from None
        self.clock = clock
        self.video_delay_s, self.reopen_s, self.mic_timeout_s = float(video_delay_s), float(reopen_s), mic_timeout_s
        self._queue: queue.SimpleQueue[tuple] = queue.SimpleQueue()
        self._stop = threading.Event()
        self.overflows = 0
        self.rate = self._open_microphone(sd, device, block_s)
        self._resampler = None
        if self.rate != SAMPLE_RATE:
            import soxr

            self._resampler = soxr.ResampleStream(self.rate, SAMPLE_RATE, 1, dtype="float32", quality="HQ")
        self.camera_index = camera
        self._capture_class = capture_class
        self._camera: Camera | None = None
        try:
            if camera is not None:
                self._camera = Camera(camera, capture=capture_class)
        except RecordingError:
            self._stream.close()
            raise RecordingError(f"no camera at {camera!r} (cv2.VideoCapture({camera!r}) did not open, or gave no "
                                 f"frame)") from None
        except BaseException:
            self._stream.close()
            raise
        self.has_video = self._camera is not None
        self.realtime = True
        self.name = f"microphone {device if device is not None else '(default)'}" + (
            f" + camera {camera!r}" if camera is not None else "")
        self._keys = keys
        self._threads: list[threading.Thread] = []

    def _open_microphone(self, sd: Any, device: int | str | None, block_s: float) -> int:
        rates = [SAMPLE_RATE]
        try:
            default = int(sd.query_devices(device, "input")["default_samplerate"])
            if default != SAMPLE_RATE:
                rates.append(default)  # many sound cards refuse 16 kHz; their own rate is resampled
        except (sd.PortAudioError, ValueError, KeyError, TypeError) as exc:
            raise RecordingError(f"no microphone found (input device {device if device is not None else 'default'}: "
                                 f"{exc})") from None
        error: Exception | None = None
        for rate in rates:
            try:
                sd.check_input_settings(device=device, channels=1, dtype="float32", samplerate=rate)
                self._stream = sd.InputStream(samplerate=rate, channels=1, dtype="float32", device=device,
                                              blocksize=max(1, int(round(block_s * rate))), callback=self._callback)
                return rate
            except (sd.PortAudioError, ValueError) as exc:
                error = exc
        raise RecordingError(f"no usable microphone (device {device if device is not None else 'default'}, "
                             f"mono at {' or '.join(map(str, rates))} Hz): {error}")

    def _callback(self, indata: np.ndarray, frames: int, time_info: Any, status: Any) -> None:
        # PortAudio's thread: the buffer is reused after the callback returns, so it is copied.
        if status:
            self.overflows += 1
        self._queue.put(("audio", indata[:, 0].copy(), self.clock()))

    def _read_camera(self) -> None:
        cam = self._camera
        while not self._stop.is_set():
            if cam is not None:
                try:
                    frame = cam.read()
                except RecordingError as exc:
                    self._queue.put(("lost", str(exc), self.clock()))
                    cam.close()
                    cam = None
                    continue
                self._queue.put(("frame", frame, self.clock() - self.video_delay_s))
                continue
            if self._stop.wait(self.reopen_s):
                return
            try:
                cam = Camera(self.camera_index, capture=self._capture_class)
            except RecordingError:
                continue
            self._camera = cam
            self._queue.put(("back", None, self.clock()))
        if cam is not None:
            cam.close()

    def __iter__(self) -> Iterator[Item]:
        clock_map = ClockMap()
        samples = 0
        reader = KeyReader(self._keys, clock=self.clock) if self._keys is not None else None
        self._stream.start()
        if self._camera is not None:
            t = threading.Thread(target=self._read_camera, name="navir-camera", daemon=True)
            t.start()
            self._threads.append(t)
        while not self._stop.is_set():
            try:
                kind, payload, host = self._queue.get(timeout=self.mic_timeout_s)
            except queue.Empty:
                now = self.clock()
                yield DeviceLost("microphone", samples / SAMPLE_RATE, now,
                                 f"no sound from the microphone for {self.mic_timeout_s:g} s")
                return
            if kind == "audio":
                x = payload if self._resampler is None else self._resampler.resample_chunk(payload)
                t = samples / SAMPLE_RATE
                samples += len(x)
                clock_map.add(host, samples / SAMPLE_RATE)
                if len(x):
                    yield AudioChunk(t, x.astype(np.float32, copy=False), host)
                if reader is not None:
                    for h in reader.poll():
                        yield KeyPress(max(0.0, clock_map.to_audio(h)), h)  # pressed before the first sample: at 0
            elif not clock_map.ready:
                continue  # before the first audio block nothing has a place on the audio clock
            elif kind == "frame":
                yield VideoFrame(clock_map.to_audio(host), payload, host)
            elif kind == "lost":
                yield DeviceLost("camera", clock_map.to_audio(host), host, payload)
            elif kind == "back":
                yield DeviceBack("camera", clock_map.to_audio(host), host)

    def close(self) -> None:
        """Stop the threads and release the devices (idempotent)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        try:
            self._stream.stop()
            self._stream.close()
        except Exception:  # noqa: BLE001 - PortAudio may have closed it already (a device gone)
            pass
        if self._camera is not None:
            self._camera.close()
