"""Noise that is not machinery: multi-talker babble, and white and pink noise.

Babble is the hardest noise for a recognizer (it is speech too).  A
:class:`BabbleNoise` draw sums 4-7 talkers, each a run of sentences (NAVIR
commands and GRID sentences, so the vocabulary is both the target's and
not) from a pool of utterances synthesised once per source, each talker at
its own level and offset.  The talkers' voices are *training* voices of
espeak-ng (and flite, where installed), never the held-out accents and
variants of the ``unseen`` speakers, so test babble shares no voice with a
test speaker; the ``train`` and ``test`` splits draw their talkers from two
disjoint speaker seed families and their mixtures from the salted streams of
:func:`.base.split_rng`, as machinery noise does.
"""

from __future__ import annotations

import functools
import threading
from typing import TYPE_CHECKING

import numpy as np

from .base import check_request, check_split, normalise, split_rng

if TYPE_CHECKING:
    from ..speakers import Speaker

__all__ = ["BabbleNoise", "ColouredNoise", "COLOURS", "BABBLE_TALKERS", "babble_talkers"]

#: Talkers summed per babble draw (inclusive range).
BABBLE_TALKERS: tuple[int, int] = (4, 7)
#: Colours of :class:`ColouredNoise` and their spectral slopes (power ~ 1/f**alpha).
COLOURS: dict[str, float] = {"white": 0.0, "pink": 1.0}
# Speaker seed families (pool seeds of navir_avsr.speech.speakers.speaker_pool) of
# the babble talkers; the corpora use pool seed 0 upwards, so these stay far away.
_TALKER_POOL_SEED = {"train": 901, "test": 902}


class ColouredNoise:
    """Stationary Gaussian noise with a 1/f**alpha power spectrum (``white`` or ``pink``)."""

    def __init__(self, colour: str, split: str = "train") -> None:
        if colour not in COLOURS:
            raise ValueError(f"unknown noise colour {colour!r}; expected one of {tuple(COLOURS)}")
        self.name = colour
        self.split = check_split(split)

    def sample(self, n_samples: int, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
        from .procedural import coloured

        check_request(n_samples, sample_rate)
        return normalise(coloured(int(n_samples), COLOURS[self.name], sample_rate, split_rng(self.split, rng)))

    def __repr__(self) -> str:
        return f"ColouredNoise({self.name!r}, split={self.split!r})"


class BabbleNoise:
    """Multi-talker babble from synthetic training voices (see the module docstring).

    Args:
        split: ``train`` or ``test``: which talker family and noise seed family.
        pool_size: utterances synthesised for the pool (on the first draw, about
            30 ms each).
    """

    name = "babble"

    def __init__(self, split: str = "train", pool_size: int = 96) -> None:
        self.split = check_split(split)
        if pool_size < 8:
            raise ValueError(f"a babble pool needs at least 8 utterances, got {pool_size}")
        from ..flite import FliteError, flite_binary

        try:
            flite_binary()
        except FliteError as exc:
            # Without flite the talkers would be others, and so would the noise: refuse.
            raise ValueError(f"noise 'babble' speaks with espeak-ng and flite voices; {exc}") from None
        self.pool_size = int(pool_size)
        self._pool: tuple[np.ndarray, ...] | None = None
        self._pool_rate: int | None = None
        self._lock = threading.Lock()

    def _utterances(self, sample_rate: int) -> tuple[np.ndarray, ...]:
        with self._lock:
            if self._pool is None or self._pool_rate != sample_rate:
                self._pool = _synthesise_pool(self.split, self.pool_size, sample_rate)
                self._pool_rate = sample_rate
            return self._pool

    def sample(self, n_samples: int, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
        check_request(n_samples, sample_rate)
        pool = self._utterances(int(sample_rate))
        r = split_rng(self.split, rng)
        n = int(n_samples)
        out = np.zeros(n, np.float64)
        for _ in range(int(r.integers(BABBLE_TALKERS[0], BABBLE_TALKERS[1] + 1))):
            # One talker: sentences back to back with short gaps, from a random point in the run.
            parts, total = [], 0
            while total < n + sample_rate:
                u = pool[int(r.integers(len(pool)))]
                gap = np.zeros(int(r.uniform(0.05, 0.4) * sample_rate), np.float32)
                parts += [u, gap]
                total += u.size + gap.size
            run = np.concatenate(parts)
            start = int(r.integers(0, run.size - n + 1))
            seg = run[start:start + n].astype(np.float64)
            p = float(np.mean(seg * seg))
            if p > 0:
                out += seg / np.sqrt(p) * 10 ** (r.uniform(-6.0, 0.0) / 20)
        return normalise(out)

    def __repr__(self) -> str:
        return f"BabbleNoise(split={self.split!r}, pool_size={self.pool_size})"


def babble_talkers(split: str, count: int) -> list[Speaker]:
    """The speakers a babble pool of ``count`` utterances of ``split`` draws on, in order, one
    utterance each (the first ``count`` of ``4 * count`` drawn).

    They are *training* voices (espeak-ng and flite), from a speaker seed family of
    their own per split (the ``train`` and ``test`` pools are different talkers), and
    none has a held-out accent or variant of the ``unseen`` speakers.
    """
    from ..speakers import speaker_pool

    return speaker_pool("train", 4 * int(count), seed=_TALKER_POOL_SEED[check_split(split)], voices="wide")


# One pool per (split, size, rate) per process: every BabbleNoise of a process (one per
# env, per evaluation, per export) shares it instead of synthesising its own (seconds each).
@functools.lru_cache(maxsize=4)
def _synthesise_pool(split: str, count: int, sample_rate: int) -> tuple[np.ndarray, ...]:
    """``count`` clean utterances by babble talkers of ``split`` (seeded; :class:`BabbleNoise` checks flite)."""
    from navir_avsr.lang.grammar import GRID, NAVIR
    from navir_avsr.media.io import resample

    from ..engines import synthesize_speaker

    talkers = babble_talkers(split, count)
    sentences = sorted(NAVIR.sentences) + sorted(GRID.sentences)[:: max(1, len(GRID.sentences) // 400)]
    rng = np.random.default_rng([_TALKER_POOL_SEED[split], count])
    out: list[np.ndarray] = []
    for speaker in talkers:
        if len(out) == count:
            break
        words = sentences[int(rng.integers(len(sentences)))].split()
        utt = synthesize_speaker(words, speaker)
        out.append(resample(utt.audio, utt.sample_rate, sample_rate).astype(np.float32))
    if len(out) < count:
        raise ValueError(f"could synthesise only {len(out)} of {count} babble utterances")
    for u in out:
        u.flags.writeable = False  # shared by every source of the process
    return tuple(out)
