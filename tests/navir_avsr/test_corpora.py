"""One corpus interface: the synthetic, folder and GRID corpora, ``--corpus`` specs, GRID models decoding GRID."""

import json
import os
import shutil

import numpy as np
import pytest
import torch

from agents.cli import main as navir
from navir_avsr.data import grid
from navir_avsr.data.corpora import ClipCorpus, CorpusError, describe_corpus
from navir_avsr.data.folder import FolderCorpus, FolderCorpusWriter
from navir_avsr.data.grid import GridClipCorpus
from navir_avsr.data.named import open_corpus
from navir_avsr.lang.grammar import GRID, NAVIR
from navir_avsr.media.clip import Clip
from navir_avsr.model.modelio import load_model_file, save_model_file
from navir_avsr.model.recognizer import ModelFileError, Recognizer
from navir_avsr.training.evaluate import evaluate
from navir_avsr.training.trainer import TrainConfig, Trainer
from tests.avsr_helpers import TINY, speechlike, tiny_corpus, tiny_model_file
from tests.corpus_helpers import folder_corpus
from tests.fixtures_grid import SENTENCES, write_grid_fixture


@pytest.fixture(scope="module")
def grid_root(tmp_path_factory):
    """The GRID fixture (s1, s2: both LipNet test speakers) plus s3, a training speaker, in a flat folder."""
    root = tmp_path_factory.mktemp("grid") / "GRID"
    files = write_grid_fixture(root)
    for kind in ("video", "audio", "align"):
        p = files["s1/bbaf2n"][kind]
        (root / "s3").mkdir(exist_ok=True)
        shutil.copy(p, root / "s3" / p.name)
    return root


@pytest.fixture(scope="module")
def gridc(grid_root, tmp_path_factory):
    return GridClipCorpus(grid_root, cache_dir=tmp_path_factory.mktemp("gridcache"))


def test_every_corpus_kind_fits_the_interface(tmp_path, gridc):
    synthetic = tiny_corpus(tmp_path)
    folder = folder_corpus(tmp_path / "f", {"ann": ["go home", "go up"]})
    for c in (synthetic, folder, gridc):
        assert isinstance(c, ClipCorpus)
        item = c.items("all")[0]
        assert item.clip_id and item.sentence and c.grammar.is_complete(item.sentence.split())
        assert isinstance(c.speaker_of(item), str)
    assert synthetic.speaker_of(synthetic.items("all")[0]) == synthetic.speakers["train"][0].id
    assert synthetic.items("all") == synthetic.all_items()
    assert describe_corpus(synthetic)["fingerprint"] == synthetic.spec.fingerprint
    assert describe_corpus(folder) == {"kind": "FolderCorpus", "root": str(folder.root), "grammar": "NAVIR"}


def test_corpus_specs(tmp_path, grid_root):
    assert isinstance(open_corpus(f"grid:{grid_root}", cache_dir=tmp_path), GridClipCorpus)
    assert open_corpus(f"grid:{grid_root}", cache_dir=tmp_path).grammar is GRID
    folder_corpus(tmp_path / "mine", {"ann": ["go home"]})
    assert isinstance(open_corpus(tmp_path / "mine"), FolderCorpus)
    for spec, why in (("", "needs a value"), ("grid:", "GRID root"), (tmp_path / "none", "no such corpus folder"),
                      (f"grid:{tmp_path / 'none'}", "does not exist"), (tmp_path, "no corpus.json")):
        with pytest.raises(CorpusError, match=why):
            open_corpus(spec)
    w = FolderCorpusWriter(tmp_path / "audio_only", NAVIR)
    w.add("a-0", Clip(speechlike(), 16000, np.zeros((0, 44, 88), np.uint8), 25.0, "go home", speaker="a"),
          has_video=False)
    w.finish()
    assert len(open_corpus(tmp_path / "audio_only")) == 1
    with pytest.raises(CorpusError, match="no clip with video"):
        open_corpus(tmp_path / "audio_only", needs_video=True)


def test_grid_lipnet_splits(gridc):
    all_ = gridc.items("all")
    assert len(all_) == 5 and {it.sentence for it in all_} == set(SENTENCES.values())
    assert {it.speaker for it in gridc.items("train")} == {"s3"}
    assert {it.speaker for it in gridc.items("unseen")} == {"s1", "s2"}  # LipNet's held-out talkers
    train, test = gridc.items("train", "overlapped"), gridc.items("test", "overlapped")
    assert train and test and not {it.stem for it in train} & {it.stem for it in test}
    assert len(train) + len(test) == 5 and len({it.clip_id for it in all_}) == 5


def test_grid_clips_are_cropped_once_and_again_when_the_source_changes(gridc, monkeypatch):
    calls = []
    real = grid.load_clip
    monkeypatch.setattr(grid, "load_clip", lambda item, **kw: calls.append(item.clip_id) or real(item, **kw))
    item = gridc.items("all")[1]
    first = gridc.load(item)
    gridc.load(item)
    assert len(calls) <= 1  # a warm cache from an earlier test needs none
    n = len(calls)
    os.utime(item.align, ns=(1, 1))  # the alignment was replaced
    again = gridc.load(item)
    assert len(calls) == n + 1 and again.sentence == first.sentence and again.frames.shape == (75, 44, 88)
    (gridc.clip_dir / f"{item.clip_id}.npz").write_bytes(b"garbage")  # a damaged cache file is rebuilt
    assert gridc.load(item).sentence == first.sentence and len(calls) == n + 2


def test_folder_corpus_splits(tmp_path):
    sentences = list(NAVIR.sentences[:6])
    c = folder_corpus(tmp_path / "five", {f"spk{i}": sentences for i in range(5)})
    held = {it.speaker for it in c.items("test")}
    assert len(held) == 1 and not held & {it.speaker for it in c.items("train")}
    assert c.items("unseen") == c.items("test") and len(c.items("all")) == 30
    tr, te = c.items("train", "overlapped"), c.items("test", "overlapped")
    assert not {it.sentence for it in tr} & {it.sentence for it in te}
    assert {it.speaker for it in tr} == {it.speaker for it in te} == set(c.speakers)
    one = folder_corpus(tmp_path / "one", {"solo": sentences})
    with pytest.raises(CorpusError, match="at least 2 speakers"):
        one.items("unseen")
    assert len(one.items("all")) == 6
    with pytest.raises(ValueError, match="unknown split"):
        one.items("everything")


@pytest.fixture(scope="module")
def grid_model(gridc, tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("gridrun")
    cfg = TrainConfig(modality="av", noise_train="clean", epochs=1, batch=2, val_count=0, protocol="overlapped",
                      out=str(out), model_kwargs=TINY, threads=1, save_every=0)
    Trainer(cfg, corpus=gridc, progress=False).run()
    return out / "last.pt"


def test_a_grid_model_records_and_decodes_the_grid_grammar(grid_model, gridc):
    assert load_model_file(grid_model)["config"]["grammar"] == "grid"
    rec = Recognizer.load(grid_model)
    assert rec.grammar is GRID and rec.info()["grammar"] == "GRID"
    clip = gridc.load(gridc.items("unseen")[0])
    r = rec.recognize(clip.audio, clip.sample_rate, clip.frames)
    assert GRID.is_complete(r.sentence.split()) and r.command is None
    out = evaluate(rec, gridc, split="unseen")
    assert out["n"] == 4 and out["command_accuracy"] == out["sentence_accuracy"]  # GRID: sentence for sentence


def test_grammars_must_match(tmp_path, gridc, grid_model):
    navir_model = tiny_model_file(tmp_path / "navir.pt", "av", quant="hybrid")
    with pytest.raises(ValueError, match="decodes the 'navir' grammar; this corpus speaks 'grid'"):
        Trainer(TrainConfig(modality="av", finetune=str(navir_model), out=str(tmp_path / "r"), noise_train="clean",
                            val_count=0, protocol="overlapped"), corpus=gridc, progress=False)
    with pytest.raises(ValueError, match="is a 'av' model; fine-tuning keeps its modality"):
        Trainer(TrainConfig(modality="audio", finetune=str(navir_model), out=str(tmp_path / "r2"),
                            noise_train="clean"), corpus=tiny_corpus(tmp_path), progress=False)
    blob = load_model_file(navir_model)
    blob["config"]["grammar"] = "klingon"
    from navir_avsr.model.modelio import build_model

    save_model_file(tmp_path / "bad.pt", build_model(blob), blob["config"])
    with pytest.raises(ModelFileError, match="unknown grammar 'klingon'"):
        Recognizer.load(tmp_path / "bad.pt")


def test_cli_train_and_eval_take_a_corpus(tmp_path, grid_root, grid_model, capsys):
    sentences = list(NAVIR.sentences[:3])
    folder_corpus(tmp_path / "mine", {"ann": sentences, "ben": sentences})
    assert navir(["avsr", "train", "--corpus", str(tmp_path / "mine"), "--modality", "audio", "--noise-train",
                  "clean", "--epochs", "1", "--batch", "2", "--max-clips", "2", "--val-count", "0", "--alpha-spec",
                  "0.125", "--threads", "1", "--no-progress", "--out", str(tmp_path / "run")]) == 0
    capsys.readouterr()
    blob = load_model_file(tmp_path / "run" / "last.pt")
    assert blob["config"]["grammar"] == "navir" and blob["extra"]["train_config"]["corpus"] == str(tmp_path / "mine")
    assert navir(["avsr", "eval", "--model", str(grid_model), "--corpus", f"grid:{grid_root}", "--cache",
                  str(tmp_path / "cache"), "--json", "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n"] == 4 and out["corpus"]["kind"] == "GridClipCorpus" and out["model"]["grammar"] == "GRID"
    assert navir(["avsr", "eval", "--model", "av", "--corpus", f"grid:{grid_root}"]) == 2
    assert "decodes the NAVIR grammar; this corpus speaks GRID" in capsys.readouterr().err
