"""Procedural stand-ins for the four UrbanSound8K machinery classes.

UrbanSound8K cannot be downloaded here, so each class is synthesised from
what makes it recognisable (docs/reference.md section 1):

* ``air_conditioner``: broadband fan turbulence (pink-ish, low-passed) with
  blade-pass tones and compressor/mains hum on top.
* ``drilling``: a harmonic motor whine (250-650 Hz) whose pitch sags and level rises when
  the bit is loaded, plus high-frequency grinding noise.
* ``engine_idling``: low-frequency firing pulses (700-1000 rpm, 4/6/8
  cylinders: 23-67 Hz) through an exhaust resonance, with cylinder imbalance.
* ``jackhammer``: impulsive broadband blows at 10-20 Hz with a chisel ring
  and a low thump, over pneumatic hiss.

Every draw picks new parameters (fundamental, harmonic roll-off, modulation,
colour) from a generator salted by the split (:func:`base.split_rng`), so
train and test noise never share a realisation. Everything is vectorised
numpy plus scipy.signal IIR filters (well over 100x real time).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import fft as sfft

# scipy.signal is imported where it is used: it costs seconds on a loaded machine, and the
# noise package is imported by the command-line parsers (NOISE_NAMES) before any noise is made.
from .base import NOISE_CLASSES, check_request, check_split, normalise, split_rng

__all__ = ["ProceduralNoise", "MachineryNoise", "generate", "coloured"]


# -- building blocks ----------------------------------------------------------
def coloured(n: int, alpha: float, sr: int, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise with a 1/f**alpha power spectrum (alpha 0 white, 1 pink)."""
    m = sfft.next_fast_len(n, real=True)  # FFT sizes with small factors only
    spec = sfft.rfft(rng.standard_normal(m))
    f = np.fft.rfftfreq(m, 1.0 / sr)
    f[0] = f[1]
    return sfft.irfft(spec * f ** (-alpha / 2.0), m)[:n]


#: Corner frequencies are rounded to 1/96 octave (0.7 % steps, inaudible) so
#: designs repeat and can be cached: scipy's design costs more than filtering.
_OCTAVE_STEPS = 96


def _sos(kind: str, freq, sr: int, order: int = 2) -> np.ndarray:
    """A Butterworth filter, with corner frequencies kept safely inside (0, Nyquist)."""
    nyq = sr / 2.0
    f = np.clip(np.atleast_1d(np.asarray(freq, dtype=float)), 10.0, 0.45 * sr) / nyq
    steps = tuple(int(round(np.log2(x) * _OCTAVE_STEPS)) for x in f)
    return _butter_cached(kind, steps, order)


@functools.lru_cache(maxsize=8192)
def _butter_cached(kind: str, steps: tuple[int, ...], order: int) -> np.ndarray:
    from scipy import signal

    f = [2.0 ** (k / _OCTAVE_STEPS) for k in steps]
    sos = signal.butter(order, f if len(f) > 1 else f[0], btype=kind, output="sos")
    return sos


def _filt(kind: str, freq, x: np.ndarray, sr: int, order: int = 2) -> np.ndarray:
    from scipy import signal

    # sosfilt's Cython kernel wants a writable buffer; the cached design is shared, so copy it.
    return signal.sosfilt(_sos(kind, freq, sr, order).copy(), x)


def _resonator(x: np.ndarray, freq: float, q: float, sr: int) -> np.ndarray:
    """Ring ``x`` through a two-pole resonance (a body or pipe mode)."""
    from scipy import signal

    freq = min(freq, 0.45 * sr)
    b, a = signal.iirpeak(freq, q, fs=sr)
    return signal.lfilter(b, a, x)


def _slow(n: int, sr: int, rate_hz: float, rng: np.random.Generator, depth: float) -> np.ndarray:
    """A smooth random curve around 1 (control points at ``rate_hz``, +-depth)."""
    n_ctrl = int(np.ceil(n / sr * rate_hz)) + 2
    ctrl = 1.0 + depth * rng.uniform(-1.0, 1.0, n_ctrl)
    # Linear between control points: the corners at a few Hz are inaudible.
    return np.interp(np.arange(n) * (rate_hz / sr), np.arange(n_ctrl), ctrl)


def _harmonics(phase: np.ndarray, amps: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sum of ``amps[k-1] * sin(k * phase + random phase)`` for k = 1..len(amps).

    Read from a one-period wavetable with linear interpolation: the cost no
    longer grows with the number of harmonics, and with 4096 points the
    interpolation error is below -90 dB for the harmonic counts used here.
    """
    size = 4096
    grid = np.arange(size + 1) * (2 * np.pi / size)  # one extra point closes the period
    k = np.arange(1, amps.size + 1)[:, None]
    table = amps @ np.sin(k * grid[None, :] + rng.uniform(0, 2 * np.pi, (amps.size, 1)))
    slope = np.diff(table)
    pos = phase * (size / (2 * np.pi))
    whole = np.floor(pos)
    i = whole.astype(np.int64) & (size - 1)  # size is a power of two: wrap by masking
    return table[i] + (pos - whole) * slope[i]


def _pulse_train(n: int, sr: int, rate_hz: float, jitter: float, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """Impulses at ``rate_hz`` with relative period jitter; returns (train, count)."""
    period = sr / rate_hz
    count = int(n / period) + 2
    gaps = period * (1.0 + jitter * rng.standard_normal(count))
    times = rng.uniform(0, period) + np.concatenate([[0.0], np.cumsum(np.maximum(gaps, 0.5 * period))[:-1]])
    idx = times.astype(int)
    idx = idx[idx < n]
    train = np.zeros(n)
    train[idx] = 1.0
    return train, idx


# -- the four classes ---------------------------------------------------------
def _air_conditioner(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    broad = coloured(n, rng.uniform(0.3, 0.9), sr, rng)
    broad = _filt("bandpass", [rng.uniform(30, 60), rng.uniform(2500, 6000)], broad, sr)
    broad *= _slow(n, sr, rng.uniform(0.5, 3.0), rng, rng.uniform(0.03, 0.12))  # fan turbulence
    broad /= np.sqrt(np.mean(broad**2))
    t = np.arange(n) / sr
    # Fan blade-pass tone and its harmonics, with a slight speed wobble.
    f_blade = rng.uniform(80, 320)
    wobble = _slow(n, sr, 0.5, rng, 0.004)
    phase = 2 * np.pi * np.cumsum(f_blade * wobble) / sr
    n_h = int(rng.integers(2, 6))
    fan = _harmonics(phase, rng.uniform(0.3, 1.0, n_h) / np.arange(1, n_h + 1) ** rng.uniform(0.5, 1.5), rng)
    # Compressor hum: harmonics of the mains frequency (the 2nd usually dominates).
    mains = rng.choice([50.0, 60.0])
    hum_amps = np.array([rng.uniform(0.2, 0.6), rng.uniform(0.5, 1.0), rng.uniform(0.1, 0.4)])
    hum = _harmonics(2 * np.pi * mains * t, hum_amps, rng)
    tones = (fan / np.sqrt(np.mean(fan**2)) * rng.uniform(0.45, 0.7)
             + hum / np.sqrt(np.mean(hum**2)) * rng.uniform(0.3, 0.5))
    return broad + tones


def _drilling(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    from scipy import signal

    f0 = rng.uniform(250, 650)
    # Load changes: segments of 0.3-1.5 s, free-running or loaded (pitch sags 8-25 %).
    seg_len = (rng.uniform(0.3, 1.5, int(n / sr / 0.3) + 2) * sr).astype(int)
    loaded = rng.random(seg_len.size) < 0.5
    sag = np.where(loaded, rng.uniform(0.75, 0.92, seg_len.size), 1.0)
    # Built at a 1 kHz control rate: the motor cannot change speed instantly,
    # so smooth over ~60 ms there, then interpolate up (cheaper than at audio rate).
    ctrl_rate = 1000
    m = int(np.ceil(n / sr * ctrl_rate)) + 1
    ctrl = np.stack([np.repeat(sag, seg_len * ctrl_rate // sr + 1)[:m],
                     np.repeat(loaded.astype(float), seg_len * ctrl_rate // sr + 1)[:m]])
    ctrl = signal.sosfiltfilt(signal.butter(1, 1.0 / (0.06 * ctrl_rate / 2), output="sos"), ctrl, axis=1)
    t_ctrl = np.arange(n) * (ctrl_rate / sr)
    speed = np.interp(t_ctrl, np.arange(m), ctrl[0])
    load = np.interp(t_ctrl, np.arange(m), ctrl[1])
    freq = f0 * speed * _slow(n, sr, 2.0, rng, 0.003)  # slight speed drift
    phase = 2 * np.pi * np.cumsum(freq) / sr
    n_h = max(1, min(int(rng.integers(6, 14)), int(0.45 * sr / (f0 * 1.02))))
    amps = np.arange(1, n_h + 1) ** -rng.uniform(0.6, 1.4) * rng.uniform(0.5, 1.0, n_h)
    whine = _harmonics(phase, amps, rng)
    whine /= np.sqrt(np.mean(whine**2))
    grind = _filt("bandpass", [rng.uniform(1000, 2500), rng.uniform(4000, 7000)], rng.standard_normal(n), sr)
    grind /= np.sqrt(np.mean(grind**2))
    level = 1.0 + rng.uniform(0.2, 0.6) * load
    return level * whine + (0.1 + 0.25 * load) * rng.uniform(0.5, 1.0) * grind


def _engine_idling(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    rpm = rng.uniform(700, 1000)
    cylinders = int(rng.choice([4, 6, 8]))
    f_fire = rpm / 60.0 * cylinders / 2.0  # four-stroke: each cylinder fires every other turn
    train, idx = _pulse_train(n, sr, f_fire, 0.01, rng)
    # Cylinder imbalance (fixed per cylinder, cycling) plus per-stroke variation.
    gains = 1.0 + rng.uniform(-0.1, 0.1, cylinders)
    train[idx] *= gains[np.arange(idx.size) % cylinders] * (1.0 + 0.05 * rng.standard_normal(idx.size))
    pulses = _resonator(train, rng.uniform(50, 160), rng.uniform(2.0, 5.0), sr)
    pulses = _filt("lowpass", rng.uniform(300, 600), pulses, sr, order=4)
    pulses /= np.sqrt(np.mean(pulses**2))
    rumble = _filt("lowpass", rng.uniform(150, 300), coloured(n, 1.0, sr, rng), sr, order=4)
    rumble /= np.sqrt(np.mean(rumble**2))
    # Valve-train ticking: a faint high band keeps it from being a pure low tone.
    tick = _filt("bandpass", [1500, 4000], rng.standard_normal(n), sr) * _filt("lowpass", f_fire, train * 50, sr)
    tick /= max(np.sqrt(np.mean(tick**2)), 1e-12)
    return pulses + rng.uniform(0.2, 0.4) * rumble + rng.uniform(0.02, 0.06) * tick


def _jackhammer(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    from scipy import signal

    rate = rng.uniform(10, 20)
    train, idx = _pulse_train(n, sr, rate, 0.02, rng)
    train[idx] *= rng.uniform(0.7, 1.0, idx.size)
    # Each blow: broadband noise with an exponential decay of 4-15 ms.
    tau = rng.uniform(0.004, 0.015) * sr
    env = signal.lfilter([1.0], [1.0, -np.exp(-1.0 / tau)], train)
    carrier = _filt("bandpass", [rng.uniform(200, 500), rng.uniform(5000, 8000)], rng.standard_normal(n), sr)
    carrier += 0.7 * _resonator(rng.standard_normal(n), rng.uniform(1000, 3000), rng.uniform(5, 15), sr)
    blows = env * carrier
    blows /= np.sqrt(np.mean(blows**2))
    thump = _resonator(train, rng.uniform(60, 120), 3.0, sr)
    thump /= np.sqrt(np.mean(thump**2))
    hiss = _filt("highpass", rng.uniform(2000, 4000), rng.standard_normal(n), sr)
    hiss /= np.sqrt(np.mean(hiss**2))
    return blows + rng.uniform(0.2, 0.5) * thump + rng.uniform(0.03, 0.08) * hiss


_GENERATORS = {
    "air_conditioner": _air_conditioner,
    "drilling": _drilling,
    "engine_idling": _engine_idling,
    "jackhammer": _jackhammer,
}
assert tuple(_GENERATORS) == NOISE_CLASSES

# Short requests get a generated second of context and are cropped from it,
# so filters and pulse trains reach steady state even for tiny excerpts.
_MIN_SECONDS = 1.0


def generate(kind: str, n_samples: int, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
    """One realisation of class ``kind`` drawn from ``rng`` as-is (no split salt), RMS 0.1.

    Prefer :class:`ProceduralNoise`, which keeps train and test noise apart.
    """
    check_request(n_samples, sample_rate)
    if kind not in _GENERATORS:
        raise ValueError(f"unknown noise class {kind!r}: expected one of {', '.join(NOISE_CLASSES)}")
    # A quarter second of lead-in lets the IIR filters settle before the excerpt starts.
    lead = sample_rate // 4
    n = max(int(n_samples), int(_MIN_SECONDS * sample_rate)) + lead
    x = _GENERATORS[kind](n, int(sample_rate), rng)[lead : lead + int(n_samples)]
    return normalise(x)


class ProceduralNoise:
    """Procedural noise of one machinery class.

    Args:
        kind: one of :data:`NOISE_CLASSES`.
        split: ``"train"`` or ``"test"``; each split has its own seed family,
            so the same ``rng`` gives different noise for train and test, and
            the same ``rng`` seed gives the same noise within a split.
    """

    def __init__(self, kind: str, split: str = "train") -> None:
        if kind not in _GENERATORS:
            raise ValueError(f"unknown noise class {kind!r}: expected one of {', '.join(NOISE_CLASSES)}")
        self.kind = kind
        self.split = check_split(split)
        self.name = kind

    def sample(self, n_samples: int, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
        """A new realisation: float32, RMS 0.1, ``n_samples`` long."""
        check_request(n_samples, sample_rate)
        return generate(self.kind, n_samples, sample_rate, split_rng(self.split, rng))

    def __repr__(self) -> str:
        return f"ProceduralNoise({self.kind!r}, split={self.split!r})"


class MachineryNoise:
    """Any of the four procedural machinery classes, chosen uniformly per draw.

    The class is picked from the salted per-draw generator, so it too follows
    the split's seed family.
    """

    name = "machinery"

    def __init__(self, split: str = "train") -> None:
        self.split = check_split(split)

    def sample(self, n_samples: int, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
        check_request(n_samples, sample_rate)
        r = split_rng(self.split, rng)
        return generate(_pick_class(r), n_samples, sample_rate, r)

    def class_of(self, rng: np.random.Generator) -> str:
        """The class :meth:`sample` draws with a generator in ``rng``'s state (the same seed, the same class)."""
        return _pick_class(split_rng(self.split, rng))

    def __repr__(self) -> str:
        return f"MachineryNoise(split={self.split!r})"


def _pick_class(r: np.random.Generator) -> str:
    return NOISE_CLASSES[int(r.integers(len(NOISE_CLASSES)))]
