"""The MP4 writer: H.264 video plus an optional AAC sound track, muxed by PyAV, written atomically.

Why PyAV: it binds FFmpeg's own libraries (libavformat/libavcodec) in-process,
so one well-kept library encodes H.264 (libx264) and AAC and muxes both into
one MP4 with exact timestamps, without a separate ``ffmpeg`` binary, a
subprocess pipe or a second muxing pass. OpenCV's ``VideoWriter`` cannot
write sound at all, and imageio-ffmpeg would need an external binary and a
remux to add the audio.

:class:`Mp4Writer` streams frames into a temporary file beside the target
(:class:`navir_avsr.media.atomic.AtomicFile`) and renames it into place only
on :meth:`Mp4Writer.finish`; :meth:`Mp4Writer.abort` (or any exception inside
a ``with`` block) removes it, so a reader never sees a half-written video under
the target name. Every MP4 of the project is written by it: episode videos
(:mod:`agents.recording`) directly, clip and camera videos through
:func:`navir_avsr.media.io.write_video`.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from .atomic import AtomicFile

__all__ = ["Mp4Writer", "AUDIO_FRAME"]

#: AAC encodes whole frames of this many samples (the encoder pads the last one).
AUDIO_FRAME = 1024


class Mp4Writer:
    """Stream RGB frames (and, once, a mono sound track) into ``path``.

    Args:
        path: the target ``.mp4``; its folder is created.
        width, height: frame size (positive even numbers: H.264 with 4:2:0 chroma needs them).
        fps: video frame rate (frames are timed ``k / fps``; a float is read as the nearest
            fraction with a denominator of at most 1001, e.g. 30000/1001).
        crf, preset: libx264 quality and speed.
        threads: libx264 threads; None lets x264 choose (from the CPU count: the bytes then
            depend on the machine), 1 encodes single-threaded (the same input gives the same
            file everywhere).
        faststart: put the index (moov) before the media, so players can start before the whole
            file has arrived.
        audio_rate: sample rate of the sound track, or None for a silent video.
        audio_bitrate: AAC bit rate, or None for the encoder's default.

    The sound track may be written before the first frame or after the last one.
    Use as a context manager, or call :meth:`finish` / :meth:`abort` yourself.

    Raises:
        ValueError: an odd or non-positive frame size, or a non-positive fps.
    """

    def __init__(self, path: str | os.PathLike, width: int, height: int, fps: float | Fraction, *, crf: int = 20,
                 preset: str = "veryfast", threads: int | None = None, faststart: bool = True,
                 audio_rate: int | None = None, audio_bitrate: int | None = 64000):
        import av  # imported here so that importing navir_avsr.media stays light

        if width % 2 or height % 2 or width < 2 or height < 2:
            raise ValueError(f"frame size must be positive and even, got {width}x{height}")
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = AtomicFile(self.path)
        self.tmp_path = self._file.tmp
        self.width, self.height = int(width), int(height)
        self.fps = Fraction(fps).limit_denominator(1001)
        self.frames = 0
        self.audio_samples = 0
        self._audio_written = False
        self._video_flushed = False
        self._done = False
        options = {"movflags": "+faststart"} if faststart else {}
        self._container = av.open(str(self.tmp_path), "w", format="mp4", options=options)
        try:
            self._video = self._container.add_stream("libx264", rate=self.fps)
            self._video.width, self._video.height = self.width, self.height
            self._video.pix_fmt = "yuv420p"  # what every player decodes
            vopts = {"crf": str(int(crf)), "preset": preset}
            if threads is not None:
                vopts["threads"] = str(int(threads))
                self._video.codec_context.thread_count = int(threads)
            self._video.options = vopts
            self._audio = None
            if audio_rate is not None:
                self._audio = self._container.add_stream("aac", rate=int(audio_rate))
                self._audio.layout = "mono"
                if audio_bitrate is not None:
                    self._audio.bit_rate = int(audio_bitrate)
        except BaseException:
            self.abort()
            raise

    # -- writing -------------------------------------------------------------------
    def write_audio(self, samples: np.ndarray, *, delay: int = 0) -> None:
        """Encode the whole sound track (float, mono, at ``audio_rate``) starting at ``t = delay / audio_rate``.

        Values are clipped to [-1, 1]; scale loud mixtures down before if their peaks matter.
        ``delay`` (samples, >= 0) starts the sound after the picture; 0 keeps the two in sync.

        Raises:
            RuntimeError: the writer has no sound track, or the track was written already.
            ValueError: a negative delay.
        """
        import av

        if delay < 0:
            raise ValueError(f"delay must be >= 0 samples, got {delay}")

        if self._audio is None:
            raise RuntimeError("this writer was opened without audio (audio_rate=None)")
        if self._audio_written:
            raise RuntimeError("write_audio() takes the whole track, once")
        x = np.clip(np.asarray(samples, np.float32).reshape(-1), -1.0, 1.0)
        rate = self._audio.codec_context.sample_rate
        for start in range(0, len(x), AUDIO_FRAME):
            chunk = np.ascontiguousarray(x[start:start + AUDIO_FRAME])
            frame = av.AudioFrame.from_ndarray(chunk[None, :], format="fltp", layout="mono")
            frame.sample_rate = rate
            frame.pts = int(delay) + start
            frame.time_base = Fraction(1, rate)
            self._container.mux(self._audio.encode(frame))
        self._container.mux(self._audio.encode(None))
        self._audio_written = True
        self.audio_samples = len(x)

    def write_frame(self, rgb: np.ndarray) -> None:
        """Append one ``(height, width, 3)`` uint8 RGB frame at time ``frames / fps``.

        Raises:
            ValueError: a frame of another shape or type.
            RuntimeError: the video was ended already (:meth:`end_video`).
        """
        import av

        if self._video_flushed:
            raise RuntimeError("the video was ended already; no frame can follow")
        img = np.asarray(rgb)
        if img.shape != (self.height, self.width, 3) or img.dtype != np.uint8:
            raise ValueError(f"expected a uint8 ({self.height}, {self.width}, 3) frame, got {img.dtype} {img.shape}")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
        frame.pts = self.frames
        frame.time_base = 1 / self.fps
        self._container.mux(self._video.encode(frame))
        self.frames += 1

    def end_video(self) -> None:
        """Flush the video encoder now (no frame may follow), e.g. to mux the sound track after the
        whole picture; :meth:`finish` does it otherwise (idempotent).

        Raises:
            RuntimeError: no frame was written.
        """
        if self._video_flushed:
            return
        if self.frames == 0:
            raise RuntimeError(f"no video frames were written to {self.path}")
        self._container.mux(self._video.encode(None))
        self._video_flushed = True

    # -- ending --------------------------------------------------------------------
    def finish(self) -> Path:
        """Flush the encoders, close the file and move it to ``path``; returns ``path``.

        Raises:
            RuntimeError: no frame was written (the temporary file is removed).
        """
        if self._done:
            return self.path
        try:
            self.end_video()
            self._container.close()
            self._file.commit()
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
        self._file.discard()

    @property
    def closed(self) -> bool:
        """True once :meth:`finish` or :meth:`abort` has run."""
        return self._done

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.finish()
        else:
            self.abort()
        return False
