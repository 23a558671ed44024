"""Shipping a checkpoint: fp16 file that loads, and a card that says how it was made and what it scores."""

import json

import pytest
import torch

from agents.cli import main as navir
from navir_avsr.model.recognizer import Recognizer
from navir_avsr.training import ship
from tests.avsr_helpers import tiny_model_file


def _log(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_wall_time_sums_resumed_segments(tmp_path):
    log = _log(tmp_path / "log.jsonl", [{"time": 100.0, "event": "start"}, {"time": 160.0, "step": 1},
                                        {"time": 500.0, "event": "start"}, {"time": 530.0, "event": "done"}])
    # the gap between the two segments (a stopped run) is not training time
    assert ship.wall_time_s(log) == pytest.approx(90.0)


def test_ship_writes_a_loadable_model_and_its_card(tmp_path, capsys):
    ckpt = tiny_model_file(tmp_path / "ckpt.pt", "av")
    log = _log(tmp_path / "log.jsonl", [{"time": 0.0, "event": "start"}, {"time": 12.5, "event": "done"}])
    dest = tmp_path / "models"
    dest.mkdir()
    # a negative first SNR as its own argument: bound to --snrs, not read as an option
    assert navir(["avsr", "ship", str(ckpt), "tiny", "--dest", str(dest), "--log", str(log), "--command",
                  "navir avsr train X", "--recipe", "bash recipes/avsr_models.sh", "--count", "2",
                  "--snrs", "-10,clean"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["model"] == str(dest / "tiny.pt") and printed["card"] == str(dest / "tiny.json")
    card = json.loads((dest / "tiny.json").read_text())
    assert printed["metrics"] == card["metrics"] and printed["bytes"] == card["file_bytes"]
    assert card["recipe"] == "bash recipes/avsr_models.sh" and card["train_commands"] == ["navir avsr train X"]
    assert card["train_wall_s_total"] == 12.5 and card["file_bytes"] == (dest / "tiny.pt").stat().st_size
    assert [m["snr_db"] for m in card["metrics"]] == [-10.0, None] and all(m["n"] == 2 for m in card["metrics"])
    assert card["versions"]["torch"] == torch.__version__
    rec = Recognizer.load(dest / "tiny.pt")
    assert rec.info()["modality"] == "av"
    # fp16 on disk: smaller than the fp32 checkpoint
    assert (dest / "tiny.pt").stat().st_size < ckpt.stat().st_size


def test_ship_cli_refuses_bad_input_before_writing(tmp_path, capsys):
    dest = tmp_path / "models"
    dest.mkdir()
    assert navir(["avsr", "ship", str(tmp_path / "missing.pt"), "tiny", "--dest", str(dest)]) == 2
    assert "no model file" in capsys.readouterr().err
    ckpt = tiny_model_file(tmp_path / "ckpt.pt", "av")
    assert navir(["avsr", "ship", str(ckpt), "tiny", "--dest", str(dest), "--snrs", "-10,loud"]) == 2
    assert "--snrs: expected a number of dB or 'clean'" in capsys.readouterr().err
    assert not any(dest.iterdir())
