"""Chatter (what is not a command) and the filler token: the lists, the vocabulary, decoding, training, listening."""

import numpy as np
import pytest
import torch

from navir_avsr.lang.chatter import CHATTER_SPLITS, chatter, chatter_grammar
from navir_avsr.lang.grammar import NAVIR, GrammarError
from navir_avsr.model.decode import FILLER, BeamDecoder, Vocab, greedy_decode
from navir_avsr.model.modelio import ModelFileError, build_model, load_model_file, with_filler
from navir_avsr.model.nn.navir import NavirAVSR
from navir_avsr.training.trainer import Trainer
from tests.avsr_helpers import TINY, tiny_corpus, tiny_model_file, tiny_train_config


def test_the_chatter_splits_are_disjoint_seeded_and_never_a_command():
    lists = {s: chatter(s) for s in CHATTER_SPLITS}
    commands = set(NAVIR.sentences)
    for a in CHATTER_SPLITS:
        assert lists[a] and not commands & set(lists[a])
        for b in CHATTER_SPLITS:
            assert a == b or not set(lists[a]) & set(lists[b])
    assert chatter("test", 5) == chatter("test", 5) != chatter("test", 5, seed=1)
    # Many use the command words: the hard cases a recognizer that knows only commands gets wrong.
    content = set(NAVIR.vocabulary) - {"the", "in", "into", "to", "up"}
    assert sum(bool(content & set(s.split())) for s in lists["test"]) > len(lists["test"]) // 2
    with pytest.raises(GrammarError, match="is a NAVIR command"):
        chatter_grammar(["go home"])
    with pytest.raises(ValueError, match="holds"):
        chatter("dev", 10_000)


def test_the_filler_takes_every_word_outside_the_vocabulary():
    plain, filled = Vocab(NAVIR), Vocab(NAVIR, filler=True)
    assert len(filled) == len(plain) + 1 and filled.filler_id == len(plain)
    assert filled.encode("who put the box in the bin") == [filled.filler_id] + plain.encode("put the box in the bin")
    assert filled.word(filled.filler_id) == FILLER
    with pytest.raises(KeyError, match="not in the"):
        plain.encode("who put the box")


def test_the_beam_never_takes_the_filler_and_the_greedy_reading_shows_it():
    vocab = Vocab(NAVIR, filler=True)
    ids = [vocab.filler_id, *vocab.encode("go home")]
    logits = np.full((2 * len(ids) + 1, len(vocab)), -5.0)
    for t in range(logits.shape[0]):
        logits[t, 0 if t % 2 == 0 else ids[t // 2]] = 5.0
    assert greedy_decode(logits, vocab).sentence == f"{FILLER} go home"
    d = BeamDecoder(NAVIR, filler=True)(logits)
    assert d.sentence == "go home" and FILLER not in d.words
    with pytest.raises(ValueError):
        BeamDecoder(NAVIR)(logits)  # a decoder without the filler refuses V + 1 logits


@pytest.mark.parametrize("fusion", [False, True])
def test_a_grown_filler_leaves_every_other_logit_as_it_was(fusion):
    torch.manual_seed(0)
    m = NavirAVSR(len(Vocab(NAVIR)), "av", **TINY, fusion=fusion).eval()
    blob = {"config": {"model": m.config, "quant": None}, "state_dict": m.state_dict()}
    grown = build_model(with_filler(blob))
    V = m.vocab_size
    x = torch.randn(5, m.head.layers[0].fc.in_features)
    with torch.no_grad():
        old, new = m.head(x), grown.head(x)
    assert grown.vocab_size == V + 1 and grown.config["filler"]
    blocks = 3 if fusion else 1
    for i in range(blocks):
        assert torch.allclose(new[:, i * (V + 1):i * (V + 1) + V], old[:, i * V:(i + 1) * V], atol=1e-6)
        assert not torch.allclose(new[:, i * (V + 1) + V], torch.zeros(5))  # the filler's logit is alive
    assert torch.allclose(new[:, blocks * (V + 1):], old[:, blocks * V:], atol=1e-6)  # the gate
    assert with_filler(with_filler(blob))["config"]["model"]["vocab_size"] == V + 1  # once only
    with pytest.raises(ModelFileError, match="quantized"):
        with_filler({**blob, "config": {**blob["config"], "quant": "hybrid"}})


def test_a_run_with_chatter_trains_the_filler_on_chatter_clips(tmp_path):
    corpus = tiny_corpus(tmp_path / "cache")
    cfg = tiny_train_config(tmp_path / "run", modality="audio", noise_train="clean", epochs=1, max_clips=4,
                            chatter_p=0.5)
    trainer = Trainer(cfg, corpus=corpus, progress=False)
    chat = [it for it in trainer.train_items if it.clip_id in trainer._chatter_ids]
    assert len(chat) == 4 and len(trainer.train_items) == 8
    assert all(it.sentence in chatter("train") for it in chat)
    assert trainer.model.config["filler"] and trainer.vocab.filler
    _, _, targets = trainer._batch(chat[:2], np.random.default_rng(0))
    assert all(trainer.vocab.filler_id in t for t in targets)
    list(trainer.steps())
    assert load_model_file(tmp_path / "run" / "last.pt")["config"]["model"]["filler"]
    # A float model without the filler grows one when chatter is added to it ...
    start = tiny_model_file(tmp_path / "plain.pt", "audio")
    grown = Trainer(tiny_train_config(tmp_path / "more", modality="audio", noise_train="clean", epochs=1,
                                      max_clips=4, chatter_p=0.25, finetune=str(start)), corpus=corpus, progress=False)
    assert grown.model.vocab_size == len(Vocab(NAVIR)) + 1
    # ... but a run resumed with chatter from a checkpoint without it is refused, not changed quietly.
    plain = tiny_train_config(tmp_path / "plain_run", modality="audio", noise_train="clean", epochs=1, max_clips=2)
    list(Trainer(plain, corpus=corpus, progress=False).steps())
    with pytest.raises(ValueError, match="no filler token"):
        Trainer(tiny_train_config(tmp_path / "plain_run", modality="audio", noise_train="clean", epochs=2,
                                  max_clips=2, chatter_p=0.25), corpus=corpus, progress=False, resume=True)
    with pytest.raises(ValueError, match="chatter_p"):
        tiny_train_config(tmp_path / "x", chatter_p=0.9)
