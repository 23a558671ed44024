"""``navir eval`` (single runs and --sweep) through the ``navir`` command."""

from __future__ import annotations

import json

import cv2
import pytest

from agents import evaluate as ev
from agents import sweep

EVAL_KEYS = {"episodes", "command_accuracy", "success_rate", "success_given_correct_decode", "per_verb",
             "mujoco_version", "model", "versions", "modality", "snr_db", "failures"}


def navir(*argv: str) -> int:
    """``navir ARGV`` as the console command runs it: its exit code (2 for bad input)."""
    from agents.cli import main

    try:
        return main(list(argv))
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code)


@pytest.fixture
def av_missing(monkeypatch, tmp_path):
    """The av model file is missing, whatever is shipped by the time the tests run."""
    real = ev._shipped_model_file
    monkeypatch.setattr(ev, "_shipped_model_file",
                        lambda m: tmp_path / "no-such-model" / f"{m}.pt" if m == "av" else real(m))


def test_bad_input_exits_2_before_any_work(no_work, av_missing, tmp_path, capsys):
    junk = tmp_path / "noise.wav"
    junk.write_text("not audio")
    cases = [
        (["--policy", "dancing"], "unknown policy 'dancing'"),
        (["--modality", "telepathy"], "unknown modality 'telepathy'"),
        (["--noise", str(tmp_path / "missing.wav")], "missing.wav"),
        (["--noise", str(junk)], "unreadable"),
        (["--noise", "thunder"], "unknown noise 'thunder'"),
        (["--episodes", "0"], "--episodes"),
        (["--modality", "av"], "av model is not available"),
        (["--verbs", "goto,fly"], "fly"),
        (["--snr-db", "loud"], "--snr-db"),
        (["--snr-db", "-10,0"], "needs --sweep"),
        (["--out-dir", str(tmp_path / "r")], "--sweep"),
        (["--out", str(tmp_path)], "is a folder"),
        (["--sweep", "--modalities", "oracle,telepathy"], "unknown modality 'telepathy'"),
        (["--sweep", "--snr-db", "-10,-10"], "repeated"),
        (["--sweep", "--out", str(tmp_path / "x.jsonl")], "--out-dir"),
    ]
    for argv, needle in cases:
        base = ["eval", "--modality", "oracle", "--episodes", "2", "--no-progress"]
        assert navir(*base, *argv) == 2, argv
        err = capsys.readouterr().err
        assert needle in err, (argv, err)
    assert no_work == []


def test_oracle_eval_prints_json(tmp_path, capsys):
    out = tmp_path / "eps.jsonl"
    assert navir("eval", "--policy", "scripted", "--modality", "oracle", "--snr-db", "-10", "--noise", "machinery",
                 "--speakers", "unseen", "--episodes", "2", "--seed", "30", "--verbs", "goto", "--out", str(out),
                 "--json", "--no-progress") == 0
    s = json.loads(capsys.readouterr().out)
    assert EVAL_KEYS <= set(s)
    assert s["episodes"] == 2 and s["modality"] == "oracle" and s["snr_db"] == -10.0
    assert s["command_accuracy"] == 1.0 and 0.0 <= s["success_rate"] <= 1.0
    assert set(s["per_verb"]) == {"goto"} and s["per_verb"]["goto"]["episodes"] == 2
    assert s["versions"]["mujoco"] == s["mujoco_version"] and s["versions"]["model"] == "oracle"
    lines = out.read_text().splitlines()
    assert sorted(json.loads(line)["seed"] for line in lines) == [30, 31]


def test_sweep_writes_jsonl_table_and_plot(av_missing, tmp_path, capsys):
    out = tmp_path / "results"
    # "-10,0" as its own argument: negative lists must not be read as options.
    assert navir("eval", "--sweep", "--snr-db", "-10,0", "--modalities", "oracle,av", "--episodes", "2",
                 "--verbs", "pick", "--out-dir", str(out), "--json", "--no-progress") == 0
    result = json.loads(capsys.readouterr().out)
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [(r["modality"], r["snr_db"], r["status"]) for r in rows] == [
        ("oracle", -10.0, "ok"), ("oracle", 0.0, "ok"), ("av", -10.0, "not available"), ("av", 0.0, "not available")]
    assert all(r["episodes"] == 2 and r["command_accuracy"] == 1.0 for r in rows[:2])
    assert "success_rate" not in rows[2]  # never a made-up number for a missing model
    assert set(result["unavailable"]) == {"av"}
    md = (out / "sweep.md").read_text()
    assert "| modality | -10 dB | 0 dB |" in md
    assert "| av | not available | not available |" in md
    ok_rate = 100 * rows[0]["success_rate"]
    assert f"| oracle | {ok_rate:.1f} |" in md
    img = cv2.imread(str(out / "success_vs_snr.png"))
    assert img is not None and img.shape[0] > 200 and img.std() > 0
    versions = json.loads((out / "versions.json").read_text())
    assert versions["mujoco"] and "not available" in versions["models"]["av"]
    assert len((out / "episodes" / "oracle_snrm10.jsonl").read_text().splitlines()) == 2


def test_interrupted_sweep_keeps_finished_cells_and_resumes(tmp_path, monkeypatch):
    """A sweep killed in its second cell keeps the first in results.jsonl and the table; --resume reuses it."""
    calls = []

    def fake_evaluate(n, **kw):
        calls.append(kw["snr_db"])
        if len(calls) == 2:
            raise KeyboardInterrupt
        return {"episodes": n, "successes": n - 1, "success_rate": (n - 1) / n, "command_accuracy": 1.0,
                "success_given_correct_decode": (n - 1) / n, "model": "oracle", "per_verb": {}, "failures": []}

    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    kw = dict(episodes=4, verbs=["goto"], progress=False)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(tmp_path, [-5.0, 5.0], ["oracle"], **kw)
    rows = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert [(r["snr_db"], r["status"]) for r in rows] == [(-5.0, "ok")]
    md = (tmp_path / "sweep.md").read_text()
    assert "| oracle | 75.0 | pending |" in md

    calls.clear()

    def second_run(n, **k):
        calls.append(k["snr_db"])
        return {"episodes": n, "successes": n, "success_rate": 1.0, "command_accuracy": 1.0,
                "success_given_correct_decode": 1.0, "model": "oracle", "per_verb": {}, "failures": []}

    monkeypatch.setattr(ev, "evaluate", second_run)
    res = sweep.run_sweep(tmp_path, [-5.0, 5.0], ["oracle"], resume=True, **kw)
    assert calls == [5.0]  # only the unfinished cell ran again
    assert [c["status"] for c in res["cells"]] == ["ok", "ok"]
    assert "| oracle | 75.0 | 100.0 |" in (tmp_path / "sweep.md").read_text()
    assert len((tmp_path / "results.jsonl").read_text().splitlines()) == 2  # the reused cell is not duplicated


def test_wilson_interval():
    lo, hi = sweep.wilson(10, 10)
    assert hi == 1.0 and 0.65 < lo < 0.75
    lo, hi = sweep.wilson(0, 10)
    assert lo == 0.0 and 0.25 < hi < 0.35


def test_decoded_modality_runs_once_a_model_is_shipped(tmp_path, monkeypatch, capsys):
    """No code change when navir_avsr/models/av.pt appears: an (untrained, tiny) av model stands in for it."""
    pytest.importorskip("torch")
    import navir_avsr.model.recognizer as recognizer

    from .avsr_helpers import tiny_model_file

    models = tmp_path / "models"
    models.mkdir()
    tiny_model_file(models / "av.pt", "av")
    monkeypatch.setattr(recognizer, "models_dir", lambda: models)
    monkeypatch.setattr(ev, "_shipped_model_file", lambda m: models / f"{m}.pt")
    assert navir("eval", "--modality", "av", "--episodes", "1", "--seed", "30", "--verbs", "goto", "--json",
                 "--no-progress") == 0
    s = json.loads(capsys.readouterr().out)
    assert s["modality"] == "av" and "sha256" in s["model"] and s["versions"]["model"] == s["model"]
    assert s["command_accuracy"] in (0.0, 1.0) and s["episodes"] == 1
    # and the sweep reports it as available, with its file and hash, beside a missing one
    assert navir("eval", "--sweep", "--snr-db", "0", "--modalities", "av,video", "--episodes", "1", "--verbs", "goto",
                 "--out-dir", str(tmp_path / "r"), "--json", "--no-progress") == 0
    res = json.loads(capsys.readouterr().out)
    assert [c["status"] for c in res["cells"]] == ["ok", "not available"]
    assert "sha256" in res["versions"]["models"]["av"]


def test_render_bad_input_exits_2_before_any_work(monkeypatch, av_missing, tmp_path, capsys):
    from agents import render

    started = []
    monkeypatch.setattr(render, "render_episode", lambda *a, **k: started.append(a) or {})
    cases = [
        (["--out", str(tmp_path / "x.avi")], ".mp4"),
        (["--out", str(tmp_path / "x.mp4"), "--camera", "ceiling"], "unknown camera 'ceiling'"),
        (["--out", str(tmp_path / "x.mp4"), "--modality", "av"], "av model is not available"),
        (["--out", str(tmp_path / "x.mp4"), "--sentence", "make me a sandwich"], "--sentence"),
        (["--out", str(tmp_path / "x.mp4"), "--noise", str(tmp_path / "none.wav")], "none.wav"),
        (["--out", str(tmp_path / "x.mp4"), "--width", "481"], "even"),
        (["--out", str(tmp_path / "x.mp4"), "--policy", "dancing"], "unknown policy"),
    ]
    for argv, needle in cases:
        assert navir("render", "--modality", "oracle", *argv) == 2, argv
        err = capsys.readouterr().err
        assert needle in err, (argv, err)
    assert started == [] and not any(tmp_path.glob("*.mp4"))
