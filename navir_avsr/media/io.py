"""Reading and writing audio (WAV) and video (MP4, MPG) files.

Libraries, and why: ``soundfile`` (libsndfile) reads every WAV flavour (PCM of
any width, float, WAVE_FORMAT_EXTENSIBLE); ``soxr`` is a
fast, high-quality resampler; PyAV wraps FFmpeg, which decodes GRID's MPEG-1
and encodes H.264 MP4 with an optional sound track, without a system ffmpeg
(encoding: :class:`navir_avsr.media.mp4.Mp4Writer`, the one MP4 writer).

All audio leaves this module as 1-D float32 in [-1, 1] at the requested rate.

A file cut short decodes without complaint in libsndfile and FFmpeg, which
return the samples that are there. :func:`read_audio` refuses a WAV whose data
chunk is shorter than its header declares (:func:`wav_shortfall`) and a file of
another format (FLAC) that yields fewer samples than its header's count;
:func:`read_any_audio` also refuses what FFmpeg decodes (MP3, M4A, a film's sound
track) to less than the duration its container declares, by more than
:data:`TRUNCATION_TOLERANCE_S`. A stream that declares no length (an MP3 without a
Xing/VBRI header, where FFmpeg estimates the duration from the file size) cannot
be checked.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path

import numpy as np

from navir_avsr.errors import NavirError

from .mp4 import AUDIO_FRAME, Mp4Writer
from .spec import SAMPLE_RATE

__all__ = ["MediaError", "TRUNCATION_TOLERANCE_S", "read_audio", "read_any_audio", "wav_shortfall", "write_wav",
           "read_video", "write_video",
           "to_mono_float", "resample", "resample_frames"]


class MediaError(NavirError, ValueError):
    """A media file that is missing, unreadable, truncated, or holds unusable samples."""


class _Truncated(MediaError):
    """A file cut short: never handed to another decoder, which would decode it as far as it goes too."""


#: How much shorter than its declared duration a decoded file may be before it counts as cut, in seconds
#: (codec priming and padding move the ends by a few milliseconds).
TRUNCATION_TOLERANCE_S = 0.05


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


def wav_shortfall(path: str | os.PathLike) -> tuple[int, int] | None:
    """``(declared, present)`` bytes of a WAV's data chunk when the file ends before the chunk does, else None.

    None too for a file that is not a RIFF/RIFX/RF64 WAV, whose header records no
    data size (0 or 0xFFFFFFFF: written as a stream), or that cannot be opened; only
    the chunk headers are read.
    """
    try:
        f = open(path, "rb")
    except OSError:
        return None
    with f:
        head = f.read(12)
        if len(head) < 12 or head[8:12] != b"WAVE" or head[:4] not in (b"RIFF", b"RIFX", b"RF64", b"BW64"):
            return None
        order = ">" if head[:4] == b"RIFX" else "<"
        end = os.fstat(f.fileno()).st_size
        pos, ds64_data = 12, None
        while pos + 8 <= end:
            f.seek(pos)
            cid, n = struct.unpack(order + "4sI", f.read(8))
            if cid == b"ds64" and n >= 16 and pos + 24 <= end:  # RF64: the 64-bit sizes (RIFF, then data)
                ds64_data = struct.unpack("<QQ", f.read(16))[1]
            if cid == b"data":
                if n == 0xFFFFFFFF and ds64_data is not None:
                    n = ds64_data
                if n in (0, 0xFFFFFFFF):
                    return None
                present = end - (pos + 8)
                return (n, present) if present < n else None
            pos += 8 + n + (n & 1)  # chunks are padded to an even size
    return None


def read_audio(path: str | os.PathLike, sample_rate: int = SAMPLE_RATE, *,
               allow_truncated: bool = False) -> np.ndarray:
    """Read a sound file as mono float32 at ``sample_rate`` (down-mixed, resampled).

    Args:
        allow_truncated: decode a WAV cut inside its sample data as far as it goes,
            instead of refusing it (:func:`wav_shortfall`).

    Raises:
        MediaError: the file is missing, unreadable or truncated (in its header, or a
            WAV inside its data), empty, or holds NaN.
    """
    import soundfile as sf

    path = Path(path)
    if not path.is_file():
        raise MediaError(f"{path}: no such audio file")
    try:
        declared = sf.info(str(path)).frames
        data, rate = sf.read(str(path), dtype="float32", always_2d=False)
    except Exception as exc:  # libsndfile raises its own error types
        raise MediaError(f"{path}: unreadable audio ({exc})") from exc
    if not allow_truncated:
        _refuse_truncated(path, len(data) / rate)
        if 0 < len(data) < declared:  # e.g. FLAC: its STREAMINFO counts the samples; a WAV's count is what it holds
            raise _Truncated(f"{path}: audio lasts {len(data) / rate:.2f} s of the {declared / rate:.2f} s its header "
                             f"declares (truncated file)")
    audio = to_mono_float(data, source=str(path))
    if audio.size == 0:
        raise MediaError(f"{path}: audio file holds no samples")
    return resample(audio, int(rate), sample_rate)


def _refuse_truncated(path: Path, seconds: float) -> None:
    cut = wav_shortfall(path)
    if cut is not None:
        declared, present = cut
        raise _Truncated(f"{path}: audio lasts {seconds:.2f} s and stops short of its header's length "
                         f"(truncated WAV: the header declares {declared} bytes of samples, the file holds {present})")


def read_any_audio(path: str | os.PathLike, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """Like :func:`read_audio`, for anything FFmpeg reads too: what libsndfile cannot open (MP3,
    M4A, the sound track of an MP4 or AVI) is decoded with PyAV.

    Raises:
        MediaError: the file is missing, neither library can read it, it is a WAV cut inside its
            data (refused as by :func:`read_audio`, not handed to FFmpeg), or it holds no usable samples.
    """
    try:
        return read_audio(path, sample_rate)
    except MediaError as first:
        if not Path(path).is_file() or isinstance(first, _Truncated):
            raise  # FFmpeg would decode a cut file as far as it goes, too
        sf_error = first
    import av

    chunks: list[np.ndarray] = []
    rate, declared_s = None, None
    try:
        with av.open(str(path)) as container:
            if not container.streams.audio:
                raise MediaError(f"{path}: no sound track ({sf_error})")
            stream = container.streams.audio[0]
            if stream.duration is not None and stream.time_base is not None:
                declared_s = float(stream.duration * stream.time_base)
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
    if declared_s is not None and audio.size / rate < declared_s - TRUNCATION_TOLERANCE_S:
        raise MediaError(f"{path}: audio lasts {audio.size / rate:.2f} s of the {declared_s:.2f} s its header "
                         f"declares (truncated file)")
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
    """Write mono audio as 16-bit PCM WAV (clipped to [-1, 1]).

    Raises:
        OSError: the file cannot be written (a full disk: its errno, which libsndfile would hide).
    """
    import io

    import soundfile as sf

    a = to_mono_float(audio, source=str(path))
    # Encoded in memory, then written by Python: libsndfile reports a failed write as "System error."
    buf = io.BytesIO()
    sf.write(buf, np.clip(a, -1.0, 1.0), sample_rate, subtype="PCM_16", format="WAV")
    Path(path).write_bytes(buf.getvalue())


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

    Encoding is single-threaded and deterministic (:mod:`navir_avsr.media.mp4`): the same frames
    give the same video bytes, call after call and whatever the machine's CPU count.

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
            # the files this function has always written.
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
