"""Reading and writing audio (WAV) and video (MP4, MPG) files.

Libraries, and why: ``soundfile`` (libsndfile) reads every WAV flavour (PCM of
any width, float, WAVE_FORMAT_EXTENSIBLE) and reports truncation; ``soxr`` is a
fast, high-quality resampler; PyAV wraps FFmpeg, which decodes GRID's MPEG-1
and encodes H.264 MP4 with an optional sound track, without a system ffmpeg
(encoding: :class:`navir_avsr.media.mp4.Mp4Writer`, the one MP4 writer).

All audio leaves this module as 1-D float32 in [-1, 1] at the requested rate.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path

import numpy as np

from navir_avsr.errors import NavirError

from .mp4 import AUDIO_FRAME, Mp4Writer
from .spec import SAMPLE_RATE

__all__ = ["MediaError", "read_audio", "read_any_audio", "write_wav", "read_video", "write_video", "to_mono_float",
           "resample", "resample_frames"]


class MediaError(NavirError, ValueError):
    """A media file that is missing, unreadable, truncated, or holds unusable samples."""


def to_mono_float(samples: np.ndarray, *, source: str = "audio") -> np.ndarray:
    """Down-mix (channels last) to mono float32 and reject non-finite samples."""
    a = np.asarray(samples)
    if a.dtype.kind in "iu":
        a = a.astype(np.float32) / float(np.iinfo(a.dtype).max)
    a = a.astype(np.float32, copy=False)
    if a.ndim == 2:
        # soundfile gives (frames, channels); averaging keeps the level of a centred source.
        a = a.mean(axis=1)
    elif a.ndim != 1:
        raise MediaError(f"{source}: expected 1-D or (samples, channels) audio, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise MediaError(f"{source}: audio holds NaN or infinite samples")
    return np.ascontiguousarray(a)


def resample(audio: np.ndarray, from_rate: int, to_rate: int) -> np.ndarray:
    """Resample mono float32 audio (identity when the rates match)."""
    if from_rate <= 0 or to_rate <= 0:
        raise MediaError(f"sample rates must be positive, got {from_rate} -> {to_rate}")
    if from_rate == to_rate or audio.size == 0:
        return audio.astype(np.float32, copy=False)
    import soxr

    return soxr.resample(audio, from_rate, to_rate, quality="HQ").astype(np.float32)


def read_audio(path: str | os.PathLike, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """Read a sound file as mono float32 at ``sample_rate`` (down-mixed, resampled).

    Raises:
        MediaError: the file is missing, unreadable or truncated, empty, or holds NaN.
    """
    import soundfile as sf

    path = Path(path)
    if not path.is_file():
        raise MediaError(f"{path}: no such audio file")
    try:
        data, rate = sf.read(str(path), dtype="float32", always_2d=False)
    except Exception as exc:  # libsndfile raises its own error types
        raise MediaError(f"{path}: unreadable audio ({exc})") from exc
    audio = to_mono_float(data, source=str(path))
    if audio.size == 0:
        raise MediaError(f"{path}: audio file holds no samples")
    return resample(audio, int(rate), sample_rate)


def read_any_audio(path: str | os.PathLike, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """Like :func:`read_audio`, for anything FFmpeg reads too: what libsndfile cannot open (MP3,
    M4A, the sound track of an MP4 or AVI) is decoded with PyAV.

    Raises:
        MediaError: the file is missing, neither library can read it, or it holds no usable samples.
    """
    try:
        return read_audio(path, sample_rate)
    except MediaError as first:
        if not Path(path).is_file():
            raise
        sf_error = first
    import av

    chunks: list[np.ndarray] = []
    rate = None
    try:
        with av.open(str(path)) as container:
            if not container.streams.audio:
                raise MediaError(f"{path}: no sound track ({sf_error})")
            stream = container.streams.audio[0]
            # One layout for every frame: planar float, mono, at the stream's own rate.
            resampler = av.AudioResampler(format="fltp", layout="mono", rate=stream.rate or None)
            for frame in container.decode(stream):
                for out in resampler.resample(frame):
                    rate = out.sample_rate
                    chunks.append(out.to_ndarray()[0])
            for out in resampler.resample(None):
                chunks.append(out.to_ndarray()[0])
    except av.error.FFmpegError as exc:
        if not chunks:
            raise MediaError(f"{path}: unreadable audio ({exc})") from exc
    if not chunks or rate is None:
        raise MediaError(f"{path}: audio file holds no samples")
    audio = to_mono_float(np.concatenate(chunks), source=str(path))
    if audio.size == 0:
        raise MediaError(f"{path}: audio file holds no samples")
    return resample(audio, int(rate), sample_rate)


def resample_frames(frames: np.ndarray, fps: float, to_fps: float) -> np.ndarray:
    """The frame nearest each ``to_fps`` instant (no blending, so lips stay sharp); identity at equal rates.

    The output covers the same duration: ``round(len(frames) * to_fps / fps)`` frames, at least one.
    """
    if fps <= 0 or to_fps <= 0:
        raise MediaError(f"frame rates must be positive, got {fps} -> {to_fps}")
    if abs(fps - to_fps) <= 0.01 or len(frames) == 0:
        return frames
    n = max(1, int(round(len(frames) * to_fps / fps)))
    return frames[np.minimum((np.arange(n) * fps / to_fps).round().astype(int), len(frames) - 1)]


def write_wav(path: str | os.PathLike, audio: np.ndarray, sample_rate: int) -> None:
    """Write mono audio as 16-bit PCM WAV (clipped to [-1, 1])."""
    import soundfile as sf

    a = to_mono_float(audio, source=str(path))
    sf.write(str(path), np.clip(a, -1.0, 1.0), sample_rate, subtype="PCM_16", format="WAV")


def write_video(
    path: str | os.PathLike,
    frames: np.ndarray,
    fps: float,
    *,
    audio: np.ndarray | None = None,
    sample_rate: int | None = None,
    crf: int = 18,
) -> None:
    """Encode frames as H.264 MP4, with an optional AAC sound track (atomically, by :class:`Mp4Writer`).

    Encoding is single-threaded, so the bytes do not depend on the machine's CPU count.

    Args:
        frames: uint8, (T, H, W) grayscale or (T, H, W, 3) RGB. Odd sizes are padded
            by one pixel (H.264 in yuv420p needs even sizes) and cropped back by
            :func:`read_video` callers that know the size.
        fps: frame rate (read as the nearest fraction with a denominator of at most 1000).
        audio: mono float32 to mux beside the picture (clipped to [-1, 1]).
        sample_rate: the rate of ``audio``; required with it.
        crf: libx264 quality.

    Raises:
        MediaError: frames that are empty or not uint8 (T,H,W[,3]), or audio without a sample rate.
    """
    f = np.asarray(frames)
    if f.dtype != np.uint8 or f.ndim not in (3, 4) or len(f) == 0:
        raise MediaError(f"{path}: frames must be non-empty uint8 (T,H,W[,3]), got {f.dtype} {f.shape}")
    if audio is not None and sample_rate is None:
        raise MediaError("sample_rate is required with audio")
    if f.ndim == 3:
        f = np.repeat(f[..., None], 3, axis=3)
    pad_h, pad_w = f.shape[1] % 2, f.shape[2] % 2
    if pad_h or pad_w:
        f = np.pad(f, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), mode="edge")
    with Mp4Writer(path, f.shape[2], f.shape[1], Fraction(fps).limit_denominator(1000), crf=crf, preset="veryfast",
                   threads=1, faststart=False, audio_rate=None if audio is None else sample_rate,
                   audio_bitrate=None) as writer:
        for img in f:
            writer.write_frame(img)
        if audio is not None:
            # The picture first, then the sound, one AAC frame late: the packet order and timing of
            # the files this function has always written (same input, same bytes).
            writer.end_video()
            writer.write_audio(to_mono_float(audio), delay=AUDIO_FRAME)


def read_video(path: str | os.PathLike, *, gray: bool = True,
               size: Sequence[int] | None = None) -> tuple[np.ndarray, float]:
    """Decode every frame of a video file.

    Args:
        gray: return (T, H, W) luminance, else (T, H, W, 3) RGB.
        size: optional (H, W) to crop to (undoing :func:`write_video`'s even padding).

    Returns:
        frames (uint8) and frames per second.

    Raises:
        MediaError: missing, unreadable, or without a decodable frame.
    """
    import av

    path = Path(path)
    if not path.is_file():
        raise MediaError(f"{path}: no such video file")
    frames: list[np.ndarray] = []
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            fps = float(stream.average_rate or stream.base_rate or 25)
            for frame in container.decode(stream):
                frames.append(frame.to_ndarray(format="gray" if gray else "rgb24"))
    except (av.error.FFmpegError, IndexError) as exc:
        if not frames:
            raise MediaError(f"{path}: unreadable video ({exc})") from exc
        # A truncated file still yields the frames before the damage; keep them.
    if not frames:
        raise MediaError(f"{path}: video holds no frames")
    out = np.stack(frames)
    if size is not None:
        out = out[:, : size[0], : size[1]]
    return out, fps
