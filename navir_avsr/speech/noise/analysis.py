"""Measurements of a noise signal's character, used to check the generators.

These are the numbers the tests assert on and ``bench/noise.py`` prints; each
captures one property docs/reference.md section 1 asks of a class (see :func:`character`).
"""

from __future__ import annotations

import numpy as np
from scipy import signal

__all__ = ["character"]


def character(x: np.ndarray, sample_rate: int) -> dict[str, float]:
    """Spectral and envelope descriptors of ``x`` (at least about a second long).

    Returns:
        flatness: spectral flatness (geometric / arithmetic mean of the PSD)
            over 100-4000 Hz; ~0.95 for white noise, ~0.6 pink, < 0.05 harmonic.
        low_fraction: share of the power below 500 Hz.
        centroid_hz: power-weighted mean frequency.
        tonal_db: strongest PSD line over its running median (about 200 Hz
            wide) in 60-4000 Hz; about 4 dB for noise without tones.
        modulation: RMS of the power envelope in 10-20 Hz relative to its mean
            (the 10-20 Hz modulation depth); ~0.05-0.4 for steady noise, > 1
            for blows at 10-20 Hz.
        pulse_rate_hz: repetition rate of the envelope in 4-150 Hz from its
            autocorrelation (the blow or firing rate of impulsive sources;
            meaningless for steady noise).
    """
    x = np.asarray(x, dtype=np.float64)
    sr = int(sample_rate)
    nper = min(x.size, 1 << int(np.round(np.log2(sr / 2))))  # ~2 Hz bins
    f, p = signal.welch(x, sr, nperseg=nper)
    band = (f >= 100) & (f <= 4000)
    flatness = float(np.exp(np.mean(np.log(p[band] + 1e-30))) / np.mean(p[band]))
    low_fraction = float(p[f < 500].sum() / p.sum())
    centroid_hz = float((f * p).sum() / p.sum())
    width = int(200 / (f[1] - f[0])) | 1
    med = signal.medfilt(p, width)
    sel = (f >= 60) & (f <= 4000)
    tonal_db = float(10 * np.log10(np.max(p[sel] / np.maximum(med[sel], 1e-30))))
    # Power envelope: x^2 low-passed at 150 Hz (keeps engine firing rates), then ~2000 samples/s.
    step = max(1, sr // 2000)
    env = signal.sosfiltfilt(signal.butter(4, 150, fs=sr, output="sos"), x * x)[::step]
    env_rate = sr / step
    fe, pe = signal.welch(env - env.mean(), env_rate, nperseg=min(env.size, int(env_rate)))
    in_band = (fe >= 10) & (fe <= 20)
    modulation = float(np.sqrt(pe[in_band].sum() * (fe[1] - fe[0])) / max(env.mean(), 1e-30))
    pulse_rate_hz = _repetition_rate(env - env.mean(), env_rate, 4.0, 150.0)
    return {
        "flatness": flatness,
        "low_fraction": low_fraction,
        "centroid_hz": centroid_hz,
        "tonal_db": tonal_db,
        "modulation": modulation,
        "pulse_rate_hz": pulse_rate_hz,
    }


def _repetition_rate(env: np.ndarray, rate: float, f_lo: float, f_hi: float) -> float:
    """Rate of the shortest lag whose autocorrelation peak is near the strongest.

    Taking the shortest strong lag, not the strongest, avoids reporting half the
    rate (a lag of two periods correlates about as well as one).
    """
    n = env.size
    spec = np.fft.rfft(env, 2 * n)
    acf = np.fft.irfft(spec * np.conj(spec))[:n]
    acf = acf / max(acf[0], 1e-30)
    lo, hi = int(rate / f_hi), min(n - 2, int(rate / f_lo))
    lags = np.arange(max(lo, 1), hi)
    vals = acf[lags]
    peaks = lags[(vals >= acf[lags - 1]) & (vals >= acf[lags + 1])]
    if peaks.size == 0 or acf[peaks].max() <= 0:
        return float("nan")  # nothing repeats
    best = acf[peaks].max()
    lag = peaks[acf[peaks] >= 0.8 * best][0]
    # Parabolic interpolation for a sub-sample lag.
    y0, y1, y2 = acf[lag - 1], acf[lag], acf[lag + 1]
    den = y0 - 2 * y1 + y2
    frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return float(rate / (lag + frac))
