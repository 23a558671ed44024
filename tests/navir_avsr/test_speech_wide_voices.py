"""The ``wide`` voice set of :func:`navir_avsr.speech.speaker_pool`: engines, voices, ranges, stability.

The ranges asserted are the ones the ``speakers`` module docstring documents.
"""

from __future__ import annotations

import math

import pytest

from navir_avsr.speech import speaker_pool
from navir_avsr.speech.engines import TRAINING_ENGINES
from navir_avsr.speech.flite import FLITE_VOICES
from navir_avsr.speech.speakers import (
    _TEMPO,
    FLITE_SHARE,
    TRAIN_ACCENTS,
    TRAIN_VARIANTS,
    UNSEEN_ACCENTS,
    UNSEEN_VARIANTS,
    VOICE_SETS,
    Speaker,
)

N = 1500


@pytest.fixture(scope="module")
def pool():
    return speaker_pool("train", N, voices="wide")


def test_wide_pool_is_deterministic_and_prefix_stable(pool):
    assert speaker_pool("train", 40, voices="wide") == pool[:40]
    assert speaker_pool("train", 40, voices="wide") == speaker_pool("train", 40, voices="wide")
    assert len({s.id for s in pool}) == N
    other = speaker_pool("train", 40, seed=1, voices="wide")
    assert not {s.id for s in other} & {s.id for s in pool[:40]}
    assert len({s.face for s in pool[:40]}) == 40


def test_about_a_quarter_of_the_wide_pool_speaks_with_flite(pool):
    engines = [s.engine for s in pool]
    assert set(engines) == {"espeak", "flite"} and set(engines) <= set(TRAINING_ENGINES)
    share = engines.count("flite") / N
    sigma = math.sqrt(FLITE_SHARE * (1 - FLITE_SHARE) / N)
    assert abs(share - FLITE_SHARE) < 4 * sigma
    # The share holds along the pool, not just overall.
    first = [s.engine for s in pool[:300]].count("flite") / 300
    assert abs(first - FLITE_SHARE) < 4 * math.sqrt(FLITE_SHARE * (1 - FLITE_SHARE) / 300)


def test_flite_speakers_use_every_flite_voice_within_their_ranges(pool):
    flite = [s for s in pool if s.engine == "flite"]
    assert {s.variant for s in flite} == set(FLITE_VOICES)
    for s in flite:
        assert s.voice == f"flite:{s.variant}"
        assert 130 <= s.rate <= 230
        assert 0 <= s.pitch <= 99 and abs(s.pitch - 50) < 50  # within half an octave of the voice's own
        assert 0 <= s.pitch_range <= 99


def test_espeak_speakers_use_only_training_accents_and_variants_within_their_ranges(pool):
    espeak = [s for s in pool if s.engine == "espeak"]
    for s in espeak:
        assert s.accent in TRAIN_ACCENTS and s.accent not in UNSEEN_ACCENTS
        assert s.variant in TRAIN_VARIANTS and s.variant not in UNSEEN_VARIANTS
        assert s.voice == f"{s.accent}+{s.variant}"
        assert 15 <= s.pitch <= 99 and 20 <= s.pitch_range <= 80
        # The rate is the drawn tempo times the variant's tempo correction.
        assert 125 - 0.5 <= s.rate / _TEMPO.get(s.variant, 1.0) <= 240 + 0.5
    assert len({s.accent for s in espeak}) == len(TRAIN_ACCENTS)
    # Wider than the espeak set's 25-75 and 140-215.
    assert min(s.pitch for s in espeak) < 25 and max(s.pitch for s in espeak) > 75
    assert min(s.rate for s in espeak) < 140 and max(s.rate for s in espeak) > 215


def test_demonic_never_gets_a_pitch_under_its_floor(pool):
    demonic = [s for s in pool if s.engine == "espeak" and s.variant == "Demonic"]
    assert demonic, "the pool is large enough to hold Demonic speakers"
    assert min(s.pitch for s in demonic) >= 30
    # The floor is Demonic's alone: other espeak voices go lower.
    assert min(s.pitch for s in pool if s.engine == "espeak" and s.variant != "Demonic") < 30


def test_unseen_pool_is_the_same_for_both_voice_sets():
    for seed in (0, 3):
        pools = [speaker_pool("unseen", 12, seed=seed, voices=v) for v in VOICE_SETS]
        assert all(p == pools[0] for p in pools)
        assert all(s.engine == "espeak" and s.accent in UNSEEN_ACCENTS and s.variant in UNSEEN_VARIANTS
                   for s in pools[0])


def test_espeak_voice_set_is_the_first_corpora_pool():
    assert speaker_pool("train", 10) == speaker_pool("train", 10, voices="espeak")
    assert speaker_pool("train", 10, voices="espeak") != speaker_pool("train", 10, voices="wide")


def test_unknown_voice_set_and_bad_seeds_are_refused():
    with pytest.raises(ValueError, match="unknown voice set"):
        speaker_pool("train", 4, voices="festival")
    with pytest.raises(ValueError, match="unknown voice set"):
        speaker_pool("unseen", 4, voices="nope")
    with pytest.raises(ValueError):
        Speaker.wide(-1)
