"""What every noise source is, and how train and test noise are kept apart.

A noise source is anything with a ``name`` and a ``sample(n, rate, rng)``
method. Procedural sources never reuse the caller's random stream directly:
each draw takes one integer from ``rng`` and combines it with a constant salt
for the split (:func:`split_rng`). Train and test draws therefore come from
two disjoint families of ``SeedSequence`` states, so no test realisation can
be produced by any training seed, while the same ``rng`` seed still
reproduces the same noise.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from navir_avsr.errors import NavirError

__all__ = ["NOISE_CLASSES", "SPLITS", "NoiseError", "NoiseSource", "split_rng", "check_split", "normalise"]

#: The UrbanSound8K machinery classes the paper mixes in.
NOISE_CLASSES: tuple[str, ...] = ("air_conditioner", "drilling", "engine_idling", "jackhammer")

#: Splits a noise source can be drawn for.
SPLITS: tuple[str, ...] = ("train", "test")

# Arbitrary fixed 64-bit constants ("noise-tr", "noise-te" in ASCII); changing
# them changes every procedural noise realisation of that split.
_SPLIT_SALT = {"train": 0x6E6F6973652D7472, "test": 0x6E6F6973652D7465}

#: RMS every procedural realisation is normalised to (mixing rescales it anyway).
_LEVEL_RMS = 0.1


class NoiseError(NavirError, ValueError):
    """A noise source that cannot give usable noise (e.g. a silent, non-finite or too short noise file)."""


@runtime_checkable
class NoiseSource(Protocol):
    """A source of noise excerpts.

    Attributes:
        name: short name recorded in :attr:`Clip.noise` (e.g. ``"jackhammer"``).
    """

    name: str

    def sample(self, n_samples: int, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n_samples`` of noise at ``sample_rate``: float32, 1-D, finite, not silent."""
        ...


def check_split(split: str) -> str:
    """Return ``split`` if it is a known split, else raise ``ValueError``."""
    if split not in SPLITS:
        raise ValueError(f"unknown noise split {split!r}: expected one of {', '.join(SPLITS)}")
    return split


def split_rng(split: str, rng: np.random.Generator) -> np.random.Generator:
    """A fresh generator for one draw, seeded from ``rng`` and salted by ``split``."""
    return np.random.default_rng([_SPLIT_SALT[check_split(split)], int(rng.integers(2**63))])


def check_request(n_samples: int, sample_rate: int) -> None:
    """Reject sizes a source cannot honour, with a message naming the bad value."""
    if int(n_samples) != n_samples or n_samples <= 0:
        raise ValueError(f"n_samples must be a positive integer, got {n_samples!r}")
    if int(sample_rate) != sample_rate or sample_rate < 4000:
        raise ValueError(f"sample_rate must be an integer >= 4000 Hz, got {sample_rate!r}")


def normalise(x: np.ndarray, rms: float = _LEVEL_RMS) -> np.ndarray:
    """Scale to the given RMS and return float32 (raises if ``x`` is silent or not finite)."""
    x = np.asarray(x, dtype=np.float64)
    power = float(np.mean(x * x)) if x.size else 0.0
    if not np.isfinite(power) or power <= 1e-20:
        raise ValueError("generated noise is silent or not finite (a bug in the generator)")
    return (x * (rms / np.sqrt(power))).astype(np.float32)
