"""Speakers: determinism, the disjoint unseen split, voices that exist, MAX_CLIP_SECONDS."""

import os

import pytest

from navir_avsr.lang.grammar import SENTENCES
from navir_avsr.media.spec import MAX_CLIP_SECONDS
from navir_avsr.speech import speakers as spk
from navir_avsr.speech.speakers import PAD_RANGE_S, RATE_RANGE, Speaker, speaker_pool
from navir_avsr.speech.synth import speak
from navir_avsr.speech.tts import synthesize


def test_pool_is_deterministic_and_distinct():
    a, b = speaker_pool("train", 12, seed=3), speaker_pool("train", 12, seed=3)
    assert a == b
    assert len({s.id for s in a}) == 12
    assert speaker_pool("train", 5, seed=3) == a[:5]
    assert not {s.id for s in a} & {s.id for s in speaker_pool("train", 12, seed=4)}
    assert len({(s.voice, s.pitch, s.rate) for s in a}) == 12


def test_unseen_split_holds_out_accents_and_variants():
    assert set(spk.TRAIN_ACCENTS).isdisjoint(spk.UNSEEN_ACCENTS)
    assert set(spk.TRAIN_VARIANTS).isdisjoint(spk.UNSEEN_VARIANTS)
    assert set(spk.TRAIN_ACCENTS) | set(spk.UNSEEN_ACCENTS) == set(spk.ACCENTS) and len(spk.ACCENTS) == 8
    train, unseen = speaker_pool("train", 200), speaker_pool("unseen", 200)
    assert {s.accent for s in train} <= set(spk.TRAIN_ACCENTS)
    assert {s.variant for s in train} <= set(spk.TRAIN_VARIANTS)
    assert {s.accent for s in unseen} == set(spk.UNSEEN_ACCENTS)
    assert {s.variant for s in unseen} <= set(spk.UNSEEN_VARIANTS)
    assert {s.voice for s in train}.isdisjoint({s.voice for s in unseen})
    with pytest.raises(ValueError, match="split"):
        Speaker.from_seed(0, "test")


def test_variants_exist_and_none_is_whispered():
    import espeakng_loader

    folder = os.path.join(espeakng_loader.get_data_path(), "voices", "!v")
    assert set(spk.VARIANTS) <= set(os.listdir(folder))
    assert not {"whisper", "whisperf", "caleb"} & set(spk.VARIANTS)
    for v in spk.VARIANTS:  # no unvoiced variant: voicing >= 25 wherever it is set
        for line in open(os.path.join(folder, v), encoding="utf-8", errors="replace"):
            if line.split()[:1] == ["voicing"]:
                assert int(line.split()[1]) >= 25, v


def test_max_clip_seconds_holds_for_the_slowest_speaker():
    slow = RATE_RANGE[0]
    # longest NAVIR sentences at the slowest rate (one voice ranks them) ...
    ranked = sorted(SENTENCES, key=lambda s: synthesize(s, "en-us", rate=slow, pitch=50).duration)[-3:]
    # ... the slowest variants, each at its tempo-corrected slowest rate ...
    def rate(v):
        return int(round(slow * spk._TEMPO.get(v, 1.0)))

    variants = sorted(spk.VARIANTS,
                      key=lambda v: synthesize(ranked[-1], f"en-us+{v}", rate=rate(v), pitch=50).duration)[-3:]
    # ... in every accent, with the longest padding.
    worst = max(
        (synthesize(s, f"{a}+{v}", rate=rate(v), pitch=50).duration, a, v, s)
        for a in spk.ACCENTS for v in variants for s in ranked
    )
    assert worst[0] + 2 * PAD_RANGE_S[1] <= MAX_CLIP_SECONDS, worst
    d, accent, variant, sentence = worst
    speaker = Speaker("worst", accent, variant, 50, rate(variant), 50, spk.Face())
    assert speak(sentence, speaker).duration <= MAX_CLIP_SECONDS
