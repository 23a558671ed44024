"""The MP4 writer: H.264 video plus an optional AAC sound track, muxed by PyAV, written atomically.

Why PyAV: it binds FFmpeg's own libraries (libavformat/libavcodec) in-process,
so one well-kept library encodes H.264 (libx264) and AAC and muxes both into
one MP4 with exact timestamps, without a separate ``ffmpeg`` binary, a
subprocess pipe or a second muxing pass. OpenCV's ``VideoWriter`` cannot
write sound at all, and imageio-ffmpeg would need an external binary and a
remux to add the audio.

:class:`Mp4Writer` streams frames into a temporary file beside the target
(:class:`navir_avsr.runtime.atomic.AtomicFile`) and renames it into place only
on :meth:`Mp4Writer.finish`; :meth:`Mp4Writer.abort` (or any exception inside
a ``with`` block) removes it, so a reader never sees a half-written video under
the target name. Every MP4 of the project is written by it: episode videos
(:mod:`agents.recording`) directly, clip and camera videos through
:func:`navir_avsr.media.io.write_video`.

Deterministic: the same frames give the same video bytes, call after call and
whatever the CPU count, given the same PyAV/FFmpeg/libx264 build (the sound
track, FFmpeg's own AAC encoder, is repeatable call after call; its float code
has CPU-specific paths, so no claim is made across CPU types). What broke that
before is pinned here:

* x264's thread count followed the CPU count: it is now a fixed number
  (``threads``, default 1), with sliced threads off;
* with x264's macroblock tree on (``mbtree``, a rate-control refinement from
  the lookahead), the same frames gave different bytes from one call to the
  next at about a third of the frame sizes tried, padded or not, and the
  difference followed what the heap held before (memory it does not
  initialise). It is off (``mbtree=0``). At the same CRF the pictures are then a
  little closer to the input and the files larger (about 1.7x for episode
  videos, 2x for lip clips); CRF + 4 gives lip clips their former size and error;
* FFmpeg's RGB-to-yuv420p conversion (libswscale) leaves the padding after each
  picture line uninitialised and has CPU-specific code paths: frames are now
  converted by :func:`yuv420p_planes` (integer BT.601 arithmetic in numpy, the
  same on every CPU) into a picture whose every byte is written.

``tests/navir_avsr/test_media_mp4.py`` encodes the same frames several times, at several
sizes, and with one CPU against all of them.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from navir_avsr.runtime.atomic import AtomicFile

__all__ = ["Mp4Writer", "AUDIO_FRAME", "yuv420p_planes"]

#: AAC encodes whole frames of this many samples (the encoder pads the last one).
AUDIO_FRAME = 1024

# BT.601 limited range ("studio swing": Y 16-235, U/V 16-240, what players assume of an untagged
# H.264 stream) in 16-bit fixed point; each chroma row sums to 0, so grey stays exactly U = V = 128.
_Y = (16829, 33039, 6416)
_U = (-9714, -19070, 28784)
_V = (28784, -24103, -4681)
# Products as lookup tables (a gather is faster than a multiply), offset and rounding folded into
# the first: Y from one pixel's R, G, B; U and V from the sums of a 2x2 block (0..1020).
_Y_LUT = tuple(np.arange(256, dtype=np.int32) * k + (((16 << 16) + (1 << 15)) if i == 0 else 0)
               for i, k in enumerate(_Y))
_U_LUT, _V_LUT = (tuple(np.arange(1021, dtype=np.int32) * k + (((128 << 18) + (1 << 17)) if i == 0 else 0)
                        for i, k in enumerate(row)) for row in (_U, _V))


def yuv420p_planes(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Y (H, W), U and V (H/2, W/2) uint8 planes of an (H, W, 3) uint8 RGB image with even H and W.

    BT.601 limited range; each chroma sample is the mean of its 2x2 block. Integer
    arithmetic with round-half-up, so every machine computes the same planes.
    """
    c = np.asarray(rgb, np.uint8)
    y = _Y_LUT[0][c[..., 0]]
    y += _Y_LUT[1][c[..., 1]]
    y += _Y_LUT[2][c[..., 2]]
    q = c.astype(np.uint16)
    s = q[0::2, 0::2] + q[1::2, 0::2] + q[0::2, 1::2] + q[1::2, 1::2]  # 2x2 block sums, per channel
    planes = [y >> 16]
    for lut in (_U_LUT, _V_LUT):
        x = lut[0][s[..., 0]]
        x += lut[1][s[..., 1]]
        x += lut[2][s[..., 2]]
        planes.append(x >> 18)
    return tuple(p.astype(np.uint8) for p in planes)


class Mp4Writer:
    """Stream RGB frames (and, once, a mono sound track) into ``path``.

    Args:
        path: the target ``.mp4``; its folder is created.
        width, height: frame size (positive even numbers: H.264 with 4:2:0 chroma needs them).
        fps: video frame rate (frames are timed ``k / fps``; a float is read as the nearest
            fraction with a denominator of at most 1001, e.g. 30000/1001).
        crf, preset: libx264 quality and speed.
        threads: libx264 frame threads, a fixed number (x264 codes a frame differently with
            another count, so it is never taken from the CPU count): the same input gives the
            same file on every machine. 1 (the default) encodes single-threaded.
        faststart: put the index (moov) before the media, so players can start before the whole
            file has arrived.
        audio_rate: sample rate of the sound track, or None for a silent video.
        audio_bitrate: AAC bit rate, or None for the encoder's default.

    The sound track may be written before the first frame or after the last one.
    Use as a context manager, or call :meth:`finish` / :meth:`abort` yourself.

    Raises:
        ValueError: an odd or non-positive frame size, a non-positive fps, or a thread count below 1.
    """

    def __init__(self, path: str | os.PathLike, width: int, height: int, fps: float | Fraction, *, crf: int = 20,
                 preset: str = "veryfast", threads: int = 1, faststart: bool = True,
                 audio_rate: int | None = None, audio_bitrate: int | None = 64000):
        import av  # imported here so that importing navir_avsr.media stays light

        if width % 2 or height % 2 or width < 2 or height < 2:
            raise ValueError(f"frame size must be positive and even, got {width}x{height}")
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be a whole number >= 1, got {threads!r}")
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
            # What would make the bytes vary is pinned (module docstring): the thread count (FFmpeg's 0
            # means "from the CPUs"), sliced threads (PyAV's default thread type turns them on), mbtree.
            self._video.codec_context.thread_count = threads
            self._video.options = {"crf": str(int(crf)), "preset": preset, "threads": str(threads),
                                   "x264-params": f"threads={threads}:sliced-threads=0:mbtree=0"}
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
        frame = av.VideoFrame(self.width, self.height, "yuv420p")  # the encoder's format: FFmpeg converts nothing
        for plane, data in zip(frame.planes, yuv420p_planes(img)):
            # Write the whole plane, the padding after each line too (FFmpeg allocates it uninitialised
            # and x264 reads some of it): repeating a line's last pixel keeps the picture unchanged.
            buf = np.frombuffer(memoryview(plane), np.uint8).reshape(plane.height, plane.line_size)
            buf[:, : data.shape[1]] = data
            buf[:, data.shape[1]:] = data[:, -1:]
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
