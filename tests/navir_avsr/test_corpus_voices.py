"""``CorpusSpec(voices=..., train_sentences=...)``: fingerprints, who says which sentence, protocols.

Nothing here synthesises a clip: membership is computed from the spec alone.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from dataclasses import asdict

import pytest

from navir_avsr.data.corpus import CLIP_FORMAT, Corpus, CorpusSpec
from navir_avsr.lang.grammar import NAVIR
from navir_avsr.speech import speaker_pool

N_SENT = len(NAVIR.sentences)


def _corpus(tmp_path, **kw) -> Corpus:
    return Corpus(CorpusSpec(**{"name": "voices-test", "unseen_speakers": 2, **kw}), cache_dir=tmp_path)


def test_new_fields_at_their_defaults_leave_the_fingerprint_alone():
    default = CorpusSpec(train_speakers=7, seed=2)
    explicit = CorpusSpec(train_speakers=7, seed=2, voices="espeak", train_sentences=0)
    assert default.fingerprint == explicit.fingerprint
    # The fingerprint of a spec with the new fields at their defaults is the one of the
    # fields the first corpora had, so their caches keep their folder names.
    legacy = {k: v for k, v in asdict(default).items() if k not in ("voices", "train_sentences")}
    blob = json.dumps({**legacy, "clip_format": CLIP_FORMAT}, sort_keys=True)
    assert default.fingerprint == hashlib.sha1(blob.encode()).hexdigest()[:10]


def test_setting_a_new_field_changes_the_fingerprint():
    base = CorpusSpec(train_speakers=7)
    prints = {base.fingerprint, CorpusSpec(train_speakers=7, voices="wide").fingerprint,
              CorpusSpec(train_speakers=7, train_sentences=46).fingerprint,
              CorpusSpec(train_speakers=7, voices="wide", train_sentences=46).fingerprint,
              CorpusSpec(train_speakers=7, train_sentences=45).fingerprint}
    assert len(prints) == 5
    # An old field still counts with the new ones at their defaults.
    assert CorpusSpec(train_speakers=8).fingerprint != base.fingerprint


def test_bad_voices_and_train_sentences_are_refused():
    with pytest.raises(ValueError, match="voice set"):
        CorpusSpec(voices="festival")
    with pytest.raises(ValueError, match="train_sentences"):
        CorpusSpec(train_sentences=-1)


def test_the_training_pool_comes_from_the_voice_set(tmp_path):
    c = _corpus(tmp_path, train_speakers=12, voices="wide", seed=4)
    assert c.speakers["train"] == speaker_pool("train", 12, seed=4, voices="wide")
    assert c.speakers["unseen"] == _corpus(tmp_path, train_speakers=12, seed=4).speakers["unseen"]


@pytest.mark.parametrize("n_speakers,k", [(6, 61), (7, 46), (3, 100)])
def test_each_training_speaker_says_exactly_k_sentences_and_they_are_covered_evenly(tmp_path, n_speakers, k):
    c = _corpus(tmp_path, train_speakers=n_speakers, train_sentences=k)
    items = c.items("train")
    per_speaker = Counter(it.speaker_index for it in items)
    assert per_speaker == {i: k for i in range(n_speakers)}
    for i in range(n_speakers):
        said = [it.sentence for it in items if it.speaker_index == i]
        assert len(set(said)) == k and said == c.sentences_of("train", i)
        assert said == [s for s in NAVIR.sentences if s in set(said)]  # grammar order
    counts = Counter(it.sentence for it in items)
    spread = [counts.get(s, 0) for s in NAVIR.sentences]
    assert max(spread) - min(spread) <= 1
    if n_speakers * k % N_SENT == 0:
        assert max(spread) == min(spread) == n_speakers * k // N_SENT


def test_train_sentences_is_deterministic_and_differs_between_speakers(tmp_path):
    a = _corpus(tmp_path, train_speakers=4, train_sentences=20)
    b = _corpus(tmp_path / "other", train_speakers=4, train_sentences=20)
    assert [it.clip_id for it in a.items("train")] == [it.clip_id for it in b.items("train")]
    assert a.sentences_of("train", 0) != a.sentences_of("train", 1)


def test_unseen_speakers_and_zero_or_too_many_say_every_sentence(tmp_path):
    c = _corpus(tmp_path, train_speakers=3, train_sentences=10)
    test = c.items("test")
    assert Counter(it.speaker_index for it in test) == {0: N_SENT, 1: N_SENT}
    assert {it.speaker_pool for it in test} == {"unseen"}
    for k in (0, N_SENT, N_SENT + 5):
        assert len(_corpus(tmp_path, train_speakers=3, train_sentences=k).items("train")) == 3 * N_SENT


def test_overlapped_protocol_stays_disjoint_with_train_sentences(tmp_path):
    c = _corpus(tmp_path, train_speakers=8, train_sentences=30)
    train = c.items("train", "overlapped")
    test = c.items("overlapped")
    assert test and train
    assert not {it.sentence for it in train} & {it.sentence for it in test}
    assert {it.sentence for it in test} <= c.heldout_sentences
    # Together they are exactly what the training pool says, nothing more.
    assert sorted(it.clip_id for it in train + test) == sorted(it.clip_id for it in c.items("train"))
    assert {it.speaker_pool for it in train + test} == {"train"}
