"""Lossy audio codecs in memory: a waveform encoded and decoded again, as a phone call or a video call hears it.

PyAV (FFmpeg, already a dependency for the MP4 files) encodes to AAC, MP3 or Opus and decodes back;
the result is resampled to the input's rate and shifted back by the codec's delay (the priming
samples each encoder puts first, found by cross-correlation with the input), so it stays aligned
with the lips and the word timings. Training uses it as an augmentation
(:func:`navir_avsr.training.augment.codec_channel`).
"""

from __future__ import annotations

import io

import numpy as np

from navir_avsr.errors import NavirError

__all__ = ["CODECS", "CodecError", "round_trip"]

#: codec name -> (PyAV encoder, container format, encoder rate in Hz, bit-rate range in bit/s).
CODECS: dict[str, tuple[str, str, int, tuple[int, int]]] = {
    "aac": ("aac", "adts", 16000, (16000, 48000)),
    "mp3": ("libmp3lame", "mp3", 16000, (16000, 48000)),
    "opus": ("libopus", "ogg", 48000, (8000, 24000)),
}
#: The most a codec may delay the signal, in samples at the input's rate (AAC's priming is 1024).
MAX_DELAY = 3000


class CodecError(NavirError, ValueError):
    """An unknown codec, a bit-rate out of its range, or audio the codec cannot take."""


def round_trip(audio: np.ndarray, sample_rate: int, codec: str, bit_rate: int) -> np.ndarray:
    """``audio`` (mono float32) through ``codec`` at ``bit_rate`` and back: same length, rate and timing.

    Raises:
        CodecError: an unknown codec or a bit-rate outside :data:`CODECS`' range for it.
    """
    import av

    from .io import resample

    if codec not in CODECS:
        raise CodecError(f"unknown codec {codec!r}; expected one of {sorted(CODECS)}")
    encoder, fmt, rate, (lo, hi) = CODECS[codec]
    if not lo <= bit_rate <= hi:
        raise CodecError(f"{codec} at {bit_rate} bit/s: expected {lo}..{hi}")
    x = np.asarray(audio, dtype=np.float32)
    y = resample(x, sample_rate, rate)
    buf = io.BytesIO()
    with av.open(buf, "w", format=fmt) as out:
        stream = out.add_stream(encoder, rate=rate, layout="mono")
        stream.bit_rate = int(bit_rate)
        frame_size = stream.codec_context.frame_size or 1024
        # the encoders take planar float; whole frames, the last padded with silence
        pad = (-y.size) % frame_size
        z = np.concatenate([y, np.zeros(pad, np.float32)]).reshape(1, -1)
        for i in range(0, z.shape[1], frame_size):
            frame = av.AudioFrame.from_ndarray(np.ascontiguousarray(z[:, i:i + frame_size]), format="fltp",
                                               layout="mono")
            frame.sample_rate = rate
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)
    buf.seek(0)
    chunks = []
    with av.open(buf, "r") as inp:
        resampler = av.AudioResampler(format="flt", layout="mono", rate=rate)
        for frame in inp.decode(audio=0):
            for f in resampler.resample(frame):
                chunks.append(f.to_ndarray().reshape(-1))
    decoded = np.concatenate(chunks) if chunks else np.zeros(0, np.float32)
    return _align(x, resample(decoded.astype(np.float32), rate, sample_rate))


def _align(ref: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``y`` shifted by the lag (0..MAX_DELAY samples) that best matches ``ref``, cut or padded to its length."""
    n = ref.size
    if y.size < n + MAX_DELAY:
        y = np.concatenate([y, np.zeros(n + MAX_DELAY - y.size, np.float32)])
    # correlation over the lags by FFT, on the whole clip
    m = 1 << int(np.ceil(np.log2(n + y.size)))
    c = np.fft.irfft(np.fft.rfft(y, m) * np.conj(np.fft.rfft(ref, m)), m)[:MAX_DELAY + 1]
    lag = int(np.argmax(c))
    return np.ascontiguousarray(y[lag:lag + n])
