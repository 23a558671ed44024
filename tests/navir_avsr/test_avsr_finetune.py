"""``navir avsr finetune``: K clips per new speaker, the same held-out clips before and after, QAT kept."""

import json

import pytest
import torch

from agents.cli import main as navir
from navir_avsr.data.corpora import CorpusError
from navir_avsr.lang.grammar import NAVIR
from navir_avsr.model.modelio import load_model_file
from navir_avsr.training.finetune import FinetuneConfig, finetune, split_per_speaker
from tests.avsr_helpers import tiny_model_file
from tests.corpus_helpers import folder_corpus

SENTENCES = list(NAVIR.sentences[::30])  # 7 sentences


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    torch.set_num_threads(1)
    return folder_corpus(tmp_path_factory.mktemp("new") / "speakers", {"ann": SENTENCES, "ben": SENTENCES[:5]})


def test_split_keeps_the_held_out_clips_whatever_k(corpus):
    items = corpus.items("all")
    tr1, te1 = split_per_speaker(corpus, items, 1, heldout=3)
    tr3, te3 = split_per_speaker(corpus, items, 2, heldout=3)
    assert te1 == te3 and len(te1) == 6  # 3 per speaker, the same clips for every K
    for tr in (tr1, tr3):
        assert not {it.clip_id for it in tr} & {it.clip_id for it in te1}
    assert [corpus.speaker_of(it) for it in tr3] == ["ann", "ann", "ben", "ben"]
    _, rest = split_per_speaker(corpus, items, 2)  # default: everything not trained on
    assert len(rest) == 7 + 5 - 4
    with pytest.raises(CorpusError, match=r"ben \(5\)"):
        split_per_speaker(corpus, items, 3, heldout=3)


def test_finetune_a_qat_model_keeps_it_quantized(corpus, tmp_path):
    start = tiny_model_file(tmp_path / "shipped.pt", "av", quant="hybrid")
    cfg = FinetuneConfig(model=str(start), out=str(tmp_path / "run"), clips_per_speaker=2, heldout_per_speaker=2,
                         steps=3, noise_train="clean", threads=1)
    r = finetune(cfg, corpus, progress=False)
    assert r["train_clips"] == 4 and r["heldout_clips"] == 4 and r["steps"] >= 3 and r["speakers"] == ["ann", "ben"]
    assert r["before"]["n"] == r["after"]["n"] == 4 and r["model_sha256"] and len(r["model_sha256"]) == 12
    a, b = load_model_file(start), load_model_file(r["finetuned"])
    assert b["config"]["quant"] == "hybrid" and b["config"]["grammar"] == "navir"
    changed = [k for k in a["state_dict"] if a["state_dict"][k].is_floating_point()
               and not torch.equal(a["state_dict"][k].float(), b["state_dict"][k].float())]
    assert any(k.endswith("weight") for k in changed)
    # The activation ranges it was calibrated with are kept, not re-calibrated on a few clips.
    assert not any(k.endswith("act_max") for k in changed)
    saved = json.loads((tmp_path / "run" / "finetune.json").read_text())
    assert saved["before"]["wer"] == r["before"]["wer"] and saved["config"]["clips_per_speaker"] == 2


def test_k_zero_only_evaluates(corpus, tmp_path):
    start = tiny_model_file(tmp_path / "m.pt", "video")
    r = finetune(FinetuneConfig(model=str(start), out=str(tmp_path / "r0"), clips_per_speaker=0, threads=1), corpus,
                 progress=False)
    assert r["finetuned"] is None and r["steps"] == 0 and r["after"] == r["before"] and r["heldout_clips"] == 12
    assert not (tmp_path / "r0" / "last.pt").exists()


def test_cli_finetune_prints_before_and_after(corpus, tmp_path, capsys):
    start = tiny_model_file(tmp_path / "f.pt", "audio")  # a float model gets a float fine-tune
    assert navir(["avsr", "finetune", "--model", str(start), "--corpus", str(corpus.root), "--out",
                  str(tmp_path / "run"), "--clips-per-speaker", "1", "--steps", "2", "--noise-train", "clean",
                  "--threads", "1", "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["train_clips"] == 2 and out["heldout_clips"] == 10 and set(out["before"]) == set(out["after"])
    assert load_model_file(out["finetuned"])["config"]["quant"] is None
    assert navir(["avsr", "finetune", "--model", str(start), "--corpus", str(corpus.root), "--out",
                  str(tmp_path / "r2"), "--clips-per-speaker", "5"]) == 2
    assert "too few clips" in capsys.readouterr().err
