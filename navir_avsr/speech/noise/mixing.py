"""Mixing speech and noise at a signal-to-noise ratio over the whole clip.

SNR is ``10*log10(P_speech / P_noise)`` with ``P`` the mean square over the
whole clip (not per segment, not speech-active frames only), so the noise is
scaled by ``sqrt(P_speech / (P_noise * 10**(snr/10)))``. The noise is looped
or cropped to the speech length first.

Headroom: if the mix would leave [-1, 1] it is scaled down as a whole so its
peak is :data:`PEAK` (speech and noise by the same factor, so the SNR is
unchanged; only the absolute level drops). Nothing is ever hard-clipped.

Bad input: ``snr_db=+inf`` returns the speech unchanged (a clean clip);
``-inf`` or NaN raises ``ValueError`` (noise only is not a speech clip);
silent speech or silent noise, empty, non-1-D or NaN/inf samples raise
``ValueError`` with a message saying which.
"""

from __future__ import annotations

import math

import numpy as np

from navir_avsr.media.clip import Clip

from .base import NoiseSource

__all__ = ["mix", "mix_parts", "measure_snr_db", "add_noise", "headroom", "PEAK"]

#: Peak of a mix that had to be scaled down (a hair under 1 so 16-bit PCM never clips).
PEAK = 0.99

# Below this mean power (RMS 1e-7, about -140 dBFS) a signal counts as silent:
# scaling noise to it would give gains of 1e6 and more, which is never meant.
_SILENT_POWER = 1e-14


def _check_signal(x: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"{what} must be a non-empty 1-D array, got shape {a.shape}")
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{what} must be numeric, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} holds NaN or infinite samples")
    return a


def _check_snr(snr_db: float) -> float:
    try:
        snr = float(snr_db)
    except (TypeError, ValueError):
        raise ValueError(f"snr_db must be a number, got {snr_db!r}") from None
    if math.isnan(snr) or snr == -math.inf:
        raise ValueError(f"snr_db must be finite or +inf (clean), got {snr_db!r}")
    return snr


def power(x: np.ndarray) -> float:
    """Mean square of ``x`` in float64."""
    x = np.asarray(x, dtype=np.float64)
    return float(np.dot(x, x) / x.size)


def headroom(x: np.ndarray) -> float:
    """The factor that brings ``x``'s peak to :data:`PEAK` if it leaves [-1, 1]; 1 if it does not (or is empty)."""
    peak = float(np.max(np.abs(x))) if x.size else 0.0
    return PEAK / peak if peak > 1.0 else 1.0


def measure_snr_db(speech: np.ndarray, noise_component: np.ndarray) -> float:
    """``10*log10(P_speech / P_noise)`` over the whole arrays (which must match in length)."""
    s = _check_signal(speech, "speech")
    n = _check_signal(noise_component, "noise")
    if s.size != n.size:
        raise ValueError(f"speech has {s.size} samples, noise {n.size}")
    pn = power(n)
    return math.inf if pn == 0 else 10.0 * math.log10(power(s) / pn)


def mix_parts(speech: np.ndarray, noise: np.ndarray, snr_db: float) -> tuple[np.ndarray, np.ndarray]:
    """The two components of :func:`mix` (float64, headroom applied): ``(speech_part, noise_part)``.

    ``mix(...) == (speech_part + noise_part).astype(float32)``; tests measure the SNR on these.
    For ``snr_db=+inf`` the noise part is zeros.
    """
    snr = _check_snr(snr_db)
    s = _check_signal(speech, "speech")
    n = _check_signal(noise, "noise")
    if snr == math.inf:
        return s, np.zeros_like(s)
    ps = power(s)
    if ps < _SILENT_POWER:
        raise ValueError(f"speech is silent (RMS {math.sqrt(ps):.2g}): no SNR can be defined")
    if n.size != s.size:
        n = np.resize(n, s.size)  # loops a shorter noise, crops a longer one
    pn = power(n)
    if pn < _SILENT_POWER:
        raise ValueError(f"noise is silent over the clip (RMS {math.sqrt(pn):.2g}): cannot scale it to an SNR")
    n = n * math.sqrt(ps / (pn * 10.0 ** (snr / 10.0)))
    k = headroom(s + n)
    if k != 1.0:
        s, n = s * k, n * k
    return s, n


def mix(speech: np.ndarray, noise: np.ndarray, snr_db: float) -> np.ndarray:
    """Speech plus noise scaled to ``snr_db`` over the whole clip, as float32.

    Args:
        speech: 1-D speech waveform.
        noise: 1-D noise, looped or cropped to the speech length.
        snr_db: target SNR in dB; ``+inf`` returns the speech unchanged.

    Raises:
        ValueError: ``snr_db`` is NaN or ``-inf``; speech or noise is silent,
            empty, not 1-D, or holds NaN/inf.
    """
    if _check_snr(snr_db) == math.inf:
        _check_signal(speech, "speech")
        return np.array(speech, dtype=np.float32)
    s, n = mix_parts(speech, noise, snr_db)
    return (s + n).astype(np.float32)


def add_noise(clip: Clip, source: NoiseSource | None, snr_db: float | None, rng: np.random.Generator) -> Clip:
    """The clip with noise from ``source`` mixed in at ``snr_db``.

    A ``None`` source or SNR, or ``snr_db=+inf``, returns the clip unchanged
    (clean: ``noise`` and ``snr_db`` stay as they were), so no clip records an
    infinite SNR.
    """
    if source is None or snr_db is None or _check_snr(snr_db) == math.inf:
        return clip
    noise = source.sample(clip.audio.size, clip.sample_rate, rng)
    return clip.with_audio(mix(clip.audio, noise, snr_db), noise=source.name, snr_db=float(snr_db))
