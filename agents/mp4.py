"""MP4 writing: H.264 video plus an AAC sound track, muxed by PyAV, written atomically.

Why PyAV: it binds FFmpeg's own libraries (libavformat/libavcodec) in-process,
so one well-kept library encodes H.264 (libx264) and AAC and muxes both into
one MP4 with exact timestamps, without a separate ``ffmpeg`` binary, a
subprocess pipe or a second muxing pass. OpenCV's ``VideoWriter`` cannot
write sound at all, and imageio-ffmpeg would need an external binary and a
remux to add the audio.

:class:`Mp4Writer` writes to a hidden temporary name beside the target and
renames it into place only on :meth:`Mp4Writer.finish`; :meth:`Mp4Writer.abort`
(or any exception inside a ``with`` block) removes the temporary file, so a
reader never sees a half-written video under the target name.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

__all__ = ["Mp4Writer", "AUDIO_FRAME"]

#: AAC encodes whole frames of this many samples (the encoder pads the last one).
AUDIO_FRAME = 1024


class Mp4Writer:
    """Stream RGB frames (and, once, a mono sound track) into ``path``.

    Args:
        path: the target ``.mp4``; its folder is created.
        width, height: frame size (even numbers: H.264 with 4:2:0 chroma needs them).
        fps: video frame rate (frames are timed ``k / fps``).
        crf, preset: libx264 quality and speed.
        audio_rate: sample rate of the sound track, or None for a silent video.
        audio_bitrate: AAC bit rate.

    Use as a context manager, or call :meth:`finish` / :meth:`abort` yourself.
    """

    def __init__(self, path: str | os.PathLike, width: int, height: int, fps: float, *, crf: int = 20,
                 preset: str = "veryfast", audio_rate: int | None = None, audio_bitrate: int = 64000):
        import av  # imported here so that importing agents stays light

        if width % 2 or height % 2 or width < 16 or height < 16:
            raise ValueError(f"frame size must be even and at least 16 px, got {width}x{height}")
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Same folder, so the final rename stays on one file system (atomic).
        self.tmp_path = self.path.with_name(f".{self.path.name}.{os.getpid()}.{id(self):x}.tmp")
        self.width, self.height = int(width), int(height)
        self.fps = Fraction(fps).limit_denominator(1001)
        self.frames = 0
        self.audio_samples = 0
        self._done = False
        self._container = av.open(str(self.tmp_path), "w", format="mp4", options={"movflags": "+faststart"})
        try:
            self._video = self._container.add_stream("libx264", rate=self.fps)
            self._video.width, self._video.height = self.width, self.height
            self._video.pix_fmt = "yuv420p"  # what every player decodes
            self._video.options = {"crf": str(int(crf)), "preset": preset}
            self._audio = None
            if audio_rate is not None:
                self._audio = self._container.add_stream("aac", rate=int(audio_rate))
                self._audio.layout = "mono"
                self._audio.bit_rate = int(audio_bitrate)
        except BaseException:
            self.abort()
            raise

    # -- writing -------------------------------------------------------------------
    def write_audio(self, samples: np.ndarray) -> None:
        """Encode the whole sound track (float, mono, at ``audio_rate``) starting at t = 0.

        Values are clipped to [-1, 1]; scale loud mixtures down before if their peaks matter.
        """
        import av

        if self._audio is None:
            raise RuntimeError("this writer was opened without audio (audio_rate=None)")
        if self.audio_samples:
            raise RuntimeError("write_audio() takes the whole track, once")
        x = np.clip(np.asarray(samples, np.float32).reshape(-1), -1.0, 1.0)
        rate = self._audio.codec_context.sample_rate
        for start in range(0, len(x), AUDIO_FRAME):
            chunk = np.ascontiguousarray(x[start:start + AUDIO_FRAME])
            frame = av.AudioFrame.from_ndarray(chunk[None, :], format="fltp", layout="mono")
            frame.sample_rate = rate
            frame.pts = start
            frame.time_base = Fraction(1, rate)
            self._container.mux(self._audio.encode(frame))
        self._container.mux(self._audio.encode(None))
        self.audio_samples = len(x)

    def write_frame(self, rgb: np.ndarray) -> None:
        """Append one ``(height, width, 3)`` uint8 RGB frame at time ``frames / fps``."""
        import av

        img = np.asarray(rgb)
        if img.shape != (self.height, self.width, 3) or img.dtype != np.uint8:
            raise ValueError(f"expected a uint8 ({self.height}, {self.width}, 3) frame, got {img.dtype} {img.shape}")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
        frame.pts = self.frames
        frame.time_base = 1 / self.fps
        self._container.mux(self._video.encode(frame))
        self.frames += 1

    # -- ending --------------------------------------------------------------------
    def finish(self) -> Path:
        """Flush the encoders, close the file and move it to ``path``; returns ``path``."""
        if self._done:
            return self.path
        try:
            if self.frames == 0:
                raise RuntimeError(f"no video frames were written to {self.path}")
            self._container.mux(self._video.encode(None))
            self._container.close()
            os.replace(self.tmp_path, self.path)
        except BaseException:
            self.abort()
            raise
        self._done = True
        return self.path

    def abort(self) -> None:
        """Drop the recording: close the container and delete the temporary file (idempotent)."""
        if self._done:
            return
        self._done = True
        try:
            self._container.close()
        except Exception:  # noqa: BLE001 - the file is being thrown away; a flush error changes nothing
            pass
        self.tmp_path.unlink(missing_ok=True)

    @property
    def closed(self) -> bool:
        return self._done

    def __enter__(self) -> "Mp4Writer":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.finish()
        else:
            self.abort()
        return False
