"""``navir avsr report`` on a GRID corpus: the paper's GRID layout (WER, unseen speakers) beside its QAT figures."""

import json

import pytest
import torch

from agents.cli import main as navir
from navir_avsr.data.grid import GridClipCorpus
from navir_avsr.lang.grammar import GRID
from navir_avsr.training.report import PAPER_GRID_QAT, make_report
from tests.avsr_helpers import tiny_model_file
from tests.fixtures_grid import write_grid_fixture


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("gridrep")
    write_grid_fixture(root / "GRID")
    corpus = GridClipCorpus(root / "GRID", cache_dir=root / "cache")
    models = {"av_noisy/qat": tiny_model_file(root / "av.pt", "av", quant="hybrid", grammar=GRID),
              "video/qat": tiny_model_file(root / "video.pt", "video", quant="hybrid", grammar=GRID)}
    return root, corpus, {k: str(v) for k, v in models.items()}


def test_paper_grid_figures():
    assert PAPER_GRID_QAT["av_noisy"]["noisy"] == 14.0 and PAPER_GRID_QAT["audio_noisy"]["noisy"] == 22.5
    assert PAPER_GRID_QAT["video"]["clean"] == PAPER_GRID_QAT["video"]["noisy"] == 35.3


def test_grid_report_layout(setup):
    root, corpus, models = setup
    blob = make_report(models, corpus, root / "out", count=None, snrs=(-10,))
    md = (root / "out" / "report.md").read_text()
    assert md.startswith("# GRID recognizer results (measured)") and blob["layout"] == "grid"
    assert "Cmd %" not in md and "LipNet's unseen-speaker split" in md
    measured, paper = md.split("## The paper's figures (QAT, GRID, unseen speakers)")
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in measured.splitlines()
            if line.startswith("| ") and "WER" not in line}
    av = blob["table"]["av_noisy"]["qat"]
    # Measured rows: WER % of the fixture's 4 unseen-speaker clips; no float models were given.
    assert rows["Noisy audio + video"][:3] == ["not trained", "not trained", f"{100 * av['clean']['wer']:.1f}"]
    assert av["clean"]["n"] == 4 and av["noisy"]["snr_db"] == -10
    assert rows["Clean audio"] == ["not trained"] * 4
    video = blob["table"]["video"]["qat"]
    assert video["clean"] is video["noisy"]  # lips hear no noise: measured once
    assert "| Noisy audio + video | not reported | 14.0 |" in paper and "| Video | 35.3 | 35.3 |" in paper
    assert "| Noisy audio | not reported | 22.5 |" in paper
    assert (root / "out" / "snr_curves.png").stat().st_size > 0
    assert json.loads((root / "out" / "results.json").read_text())["layout"] == "grid"


def test_navir_models_are_refused_on_grid(setup, capsys):
    root, corpus, models = setup
    with pytest.raises(ValueError, match="decodes the NAVIR grammar; the corpus speaks GRID"):
        make_report({"av_noisy/qat": "av"}, corpus, root / "bad", count=1)
    assert navir(["avsr", "report", "--corpus", f"grid:{root / 'GRID'}", "--cache", str(root / "cache"),
                  "--model", f"video/qat={models['video/qat']}", "--out", str(root / "cli"), "--snrs=-10"]) == 0
    assert "GRID recognizer results" in (root / "cli" / "report.md").read_text()
    capsys.readouterr()
    assert navir(["avsr", "report", "--corpus", f"grid:{root / 'GRID'}", "--cache", str(root / "cache"),
                  "--out", str(root / "cli2")]) == 2  # the shipped NAVIR models do not decode GRID
    assert "GRID" in capsys.readouterr().err


def test_a_model_path_not_trained_yet_is_reported_as_a_missing_file(setup, capsys, tmp_path, monkeypatch):
    """The README's GRID report before its QAT run: the file is missing, and the message says so."""
    root, _, _ = setup
    monkeypatch.chdir(tmp_path)
    assert navir(["avsr", "report", "--corpus", f"grid:{root / 'GRID'}", "--cache", str(root / "cache"),
                  "--model", "av_noisy/qat=runs/grid_av_qat/last.pt", "--out", "out/grid"]) == 2
    err = capsys.readouterr().err
    assert "runs/grid_av_qat/last.pt: no such model file" in err and "no model named" not in err
    assert not (tmp_path / "out").exists()
