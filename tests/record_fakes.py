"""A fake ``sounddevice`` module and a fake ``cv2.VideoCapture``, fed from files, that keep the real APIs' contracts.

sounddevice (PortAudio) contracts kept here, from sounddevice 0.5's source and docs:

* ``InputStream(samplerate=, blocksize=, device=, channels=, dtype=, callback=, ...)`` checks its
  settings when it is made (:func:`check_input_settings`): no input device, more channels than
  the device has or an unsupported rate raise ``PortAudioError``; an unknown dtype ``ValueError``.
* The callback runs on PortAudio's thread as ``callback(indata, frames, time, status)`` with
  ``indata`` of shape ``(frames, channels)`` and the stream's dtype, and that buffer is *reused*:
  a caller must copy it inside the callback.  Here it is overwritten (NaN) as soon as the
  callback returns, so code that keeps it without copying gets garbage, as it would on hardware.
* ``read()`` on a stream opened with a callback raises ``PortAudioError`` (paCanNotReadFromACallbackStream);
  ``start()`` on a closed stream raises ``PortAudioError`` (paBadStreamPtr).
* After ``stop()`` returns no callback runs; ``close()`` stops first.  ``with`` starts and stops/closes.
* A microphone never runs dry: the file repeats.

cv2.VideoCapture contracts: ``isOpened()`` is False for an index with no camera, and then
``read()`` returns ``(False, None)``; ``read()`` returns ``(True, frame)`` with a new BGR
``uint8 (H, W, 3)`` array per call; after ``release()`` it returns ``(False, None)``; ``get()``
of a property the backend does not know returns 0.0.

Both run ``speed`` times faster than real time, so a 1 s recording takes 1/speed s.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

_DTYPES = ("float32", "int32", "int16", "int8", "uint8", "float64")


class PortAudioError(Exception):
    def __str__(self) -> str:
        msg = self.args[0] if self.args else ""
        return f"{msg} [PaErrorCode {self.args[1]}]" if len(self.args) > 1 else msg


class FakeSoundDevice:
    """Stands in for the ``sounddevice`` module: one mono input device playing ``wav`` (None: no device)."""

    PortAudioError = PortAudioError

    def __init__(self, wav: str | Path | None, *, speed: float = 20.0, rates=(16000, 44100, 48000)) -> None:
        self.wav, self.speed, self.rates = wav, float(speed), tuple(rates)
        self.streams: list[FakeInputStream] = []
        if wav is not None:
            import soundfile as sf

            self.samples, self.file_rate = sf.read(str(wav), dtype="float32", always_2d=False)

    def query_devices(self, device=None, kind=None):
        if self.wav is None:
            raise PortAudioError("Error querying device -1")
        return {"name": "fake mic", "max_input_channels": 1, "default_samplerate": 48000.0}

    def check_input_settings(self, device=None, channels=None, dtype=None, extra_settings=None, samplerate=None):
        info = self.query_devices(device, "input")
        if dtype is not None and str(np.dtype(dtype)) not in _DTYPES:
            raise ValueError(f"Invalid input sample format: {dtype!r}")
        if channels is not None and not 1 <= channels <= info["max_input_channels"]:
            raise PortAudioError("Error opening InputStream: Invalid number of channels", -9998)
        if samplerate is not None and samplerate not in self.rates:
            raise PortAudioError("Error opening InputStream: Invalid sample rate", -9997)

    def InputStream(self, **kwargs) -> FakeInputStream:
        stream = FakeInputStream(self, **kwargs)
        self.streams.append(stream)
        return stream

    def source_at(self, rate: int) -> np.ndarray:
        from navir_avsr.media.io import resample

        return resample(self.samples, int(self.file_rate), int(rate))


class FakeInputStream:
    def __init__(self, sd: FakeSoundDevice, samplerate=None, blocksize=None, device=None, channels=None, dtype=None,
                 latency=None, extra_settings=None, callback=None, finished_callback=None, clip_off=None,
                 dither_off=None, never_drop_input=None, prime_output_buffers_using_stream_callback=None) -> None:
        sd.check_input_settings(device=device, channels=channels, dtype=dtype, samplerate=samplerate)
        self.sd = sd
        self.samplerate = float(samplerate or 48000)
        self.channels = int(channels or 1)
        self.dtype = str(np.dtype(dtype or "float32"))
        self.blocksize = int(blocksize or 256)
        self._callback = callback
        self._buffer = np.zeros((self.blocksize, self.channels), self.dtype)  # PortAudio's, reused
        self._source = sd.source_at(int(self.samplerate))
        self._pos = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.closed = False
        self.error: BaseException | None = None

    @property
    def active(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def stopped(self) -> bool:
        return not self.active

    def start(self) -> None:
        if self.closed:
            raise PortAudioError("Error starting stream: Invalid stream pointer", -9988)
        if self.active:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = self.blocksize / self.samplerate / self.sd.speed
        n = len(self._source)
        while not self._stop.is_set():
            idx = (self._pos + np.arange(self.blocksize)) % n
            self._pos += self.blocksize
            block = self._source[idx]
            if self.dtype.startswith("int"):
                block = np.round(block * np.iinfo(self.dtype).max)
            self._buffer[:] = block[:, None].astype(self.dtype)
            t = SimpleNamespace(inputBufferAdcTime=self._pos / self.samplerate, currentTime=self._pos / self.samplerate)
            try:
                if self._callback is not None:
                    self._callback(self._buffer, self.blocksize, t, _NoStatus())
            except BaseException as exc:  # sounddevice aborts the stream on a callback error
                self.error = exc
                return
            if self._buffer.dtype.kind == "f":
                self._buffer.fill(np.nan)  # PortAudio writes the next block here
            time.sleep(period)

    def read(self, frames: int):
        if self._callback is not None:
            raise PortAudioError("Error reading from stream: Can not read from a callback stream", -9977)
        raise NotImplementedError("the fake implements callback streams only")

    def stop(self, ignore_errors: bool = True) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def abort(self, ignore_errors: bool = True) -> None:
        self.stop()

    def close(self, ignore_errors: bool = True) -> None:
        self.stop()
        self.closed = True

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *args) -> None:
        self.stop()
        self.close()


class _NoStatus:
    """sounddevice.CallbackFlags with no flag set: falsy."""

    def __bool__(self) -> bool:
        return False


CAP_PROP_FPS = 5  # cv2's value


class FakeVideoCapture:
    """``cv2.VideoCapture(index)`` for one camera at ``index`` that shows the frames of ``video`` (looped)."""

    def __init__(self, index, *, video: str | Path, camera_index: int = 0, speed: float = 20.0) -> None:
        from navir_avsr.media.io import read_video

        self._open = index == camera_index
        rgb, self.fps = read_video(video, gray=False)
        self._frames = np.ascontiguousarray(rgb[..., ::-1])  # OpenCV delivers BGR
        self._i = 0
        self.speed = float(speed)
        self.reads = 0

    @classmethod
    def factory(cls, video, **kw):
        return lambda index: cls(index, video=video, **kw)

    def isOpened(self) -> bool:
        return self._open

    def read(self, image=None):
        if not self._open:
            return False, None
        time.sleep(1.0 / self.fps / self.speed)  # a camera delivers one frame per period
        frame = self._frames[self._i % len(self._frames)].copy()
        self._i += 1
        self.reads += 1
        return True, frame

    def get(self, prop: int) -> float:
        return float(self.fps) if prop == CAP_PROP_FPS else 0.0

    def release(self) -> None:
        self._open = False
