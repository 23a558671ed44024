"""agents.sweep: nothing lost when a sweep is cut (a cell resumes where it stopped) and failures are not hidden."""

from __future__ import annotations

import json

import pytest

from agents import evaluate as ev
from agents import factory, sweep

#: Fields that differ between two runs of the same episodes (times, and the folder they were written to).
TIMING = {"wall_s", "env_build_s", "finished_unix", "total_wall_s", "mean_episode_wall_s", "p95_episode_wall_s",
          "max_episode_wall_s", "jsonl", "episodes_jsonl", "reused"}


def _rows(path) -> list[dict]:
    """The parseable lines of ``path`` without their timing fields."""
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append({k: v for k, v in json.loads(line).items() if k not in TIMING})
        except ValueError:
            continue
    return out


def _episodes(path) -> list[dict]:
    return sorted(_rows(path), key=lambda r: r["index"])


def navir(*argv: str) -> int:
    from agents.cli import main

    try:
        return main(list(argv))
    except SystemExit as exc:
        return int(exc.code)


@pytest.fixture
def counted(monkeypatch):
    """Count the episodes that run (in this process: one worker); ``stop_at`` makes that call raise."""
    real = ev.run_episode
    state = {"calls": [], "stop_at": None}

    def run_episode(env_kwargs, seed, *a, **k):
        state["calls"].append(seed)
        if len(state["calls"]) == state["stop_at"]:
            raise KeyboardInterrupt  # what a Ctrl-C in the middle of a cell looks like
        return real(env_kwargs, seed, *a, **k)

    monkeypatch.setattr(ev, "run_episode", run_episode)
    return state


def test_a_sweep_cut_inside_a_cell_resumes_that_cell_where_it_stopped(tmp_path, counted):
    kw = dict(episodes=4, verbs=["goto"], progress=False, seed=5)
    full = sweep.run_sweep(tmp_path / "full", [-5.0, 5.0], ["oracle"], **kw)
    assert len(counted["calls"]) == 8 and [c["status"] for c in full["cells"]] == ["ok", "ok"]

    cut = tmp_path / "cut"
    counted.update(calls=[], stop_at=7)  # the first cell, then two episodes of the second
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(cut, [-5.0, 5.0], ["oracle"], **kw)
    cell = cut / "episodes" / "oracle_snrp5.jsonl"
    kept = [json.loads(line) for line in cell.read_text().splitlines()]
    assert [r["index"] for r in kept] == [0, 1]

    counted.update(calls=[], stop_at=None)
    res = sweep.run_sweep(cut, [-5.0, 5.0], ["oracle"], resume=True, **kw)
    assert counted["calls"] == [7, 8]  # only the episodes the cut cell lacked (seeds 5 + 2, 5 + 3)
    assert [c["status"] for c in res["cells"]] == ["ok", "ok"] and res["errored_cells"] == []
    again = [json.loads(line) for line in cell.read_text().splitlines()]
    assert again[:2] == kept  # the finished episodes are the very records written before the cut
    assert _rows(cut / "results.jsonl") == _rows(tmp_path / "full" / "results.jsonl")
    for name in ("oracle_snrm5.jsonl", "oracle_snrp5.jsonl"):
        assert _episodes(cut / "episodes" / name) == _episodes(tmp_path / "full" / "episodes" / name)
    assert (cut / "sweep.md").read_bytes() == (tmp_path / "full" / "sweep.md").read_bytes()


def test_a_cells_episodes_file_of_another_run_is_started_afresh_on_resume(tmp_path, counted):
    kw = dict(episodes=2, verbs=["goto"], progress=False)
    (tmp_path / "episodes").mkdir()
    cell = tmp_path / "episodes" / "oracle_snrp0.jsonl"
    cell.write_text(json.dumps({"index": 0, "seed": 0}) + "\n")  # no run settings: not this sweep's
    res = sweep.run_sweep(tmp_path, [0.0], ["oracle"], resume=True, **kw)
    assert [c["status"] for c in res["cells"]] == ["ok"] and len(counted["calls"]) == 2
    assert [json.loads(line)["run"]["episodes"] for line in cell.read_text().splitlines()] == [2, 2]


def _fake_summary(n: int) -> dict:
    return {"episodes": n, "successes": n, "success_rate": 1.0, "command_accuracy": 1.0,
            "success_given_correct_decode": 1.0, "model": "oracle", "per_verb": {}, "failures": [], "errors": 0}


def test_results_jsonl_lines_stay_whole_after_a_torn_line(tmp_path, monkeypatch):
    """A kill that tore the last line of results.jsonl must not glue the resumed sweep's next line onto it."""
    calls = []

    def fake_evaluate(n, **kw):
        calls.append(kw["snr_db"])
        if kw["snr_db"] == 5.0 and len(calls) == 2:
            raise KeyboardInterrupt
        return _fake_summary(n)

    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    kw = dict(episodes=3, verbs=["goto"], progress=False)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(tmp_path, [-5.0, 5.0], ["oracle"], **kw)
    results = tmp_path / "results.jsonl"
    with results.open("a") as f:
        f.write('{"modality": "oracle", "snr_db": 5.0, "sta')  # a row cut by a kill
    res = sweep.run_sweep(tmp_path, [-5.0, 5.0], ["oracle"], resume=True, **kw)
    assert calls == [-5.0, 5.0, 5.0]
    rows = _rows(results)
    assert [(r["snr_db"], r["status"]) for r in rows] == [(-5.0, "ok"), (5.0, "ok")]
    assert [c["status"] for c in res["cells"]] == ["ok", "ok"]
    calls.clear()
    sweep.run_sweep(tmp_path, [-5.0, 5.0], ["oracle"], resume=True, **kw)
    assert calls == []  # both rows read back: nothing runs again


def test_an_errored_cell_fails_the_sweep_command(tmp_path, monkeypatch, capsys):
    def fake_evaluate(n, **kw):
        if kw["snr_db"] == 0.0:
            raise RuntimeError("the GL context went away")
        return _fake_summary(n)

    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    real = factory.shipped_model_file
    monkeypatch.setattr(factory, "shipped_model_file",
                        lambda m: tmp_path / "no-such-model" / f"{m}.pt" if m == "av" else real(m))
    argv = ["eval", "--sweep", "--snr-db", "-10,0", "--episodes", "2", "--verbs", "goto", "--json", "--no-progress"]
    assert navir(*argv, "--modalities", "oracle,av", "--out-dir", str(tmp_path / "a")) == 1
    out = capsys.readouterr()
    res = json.loads(out.out)  # the summary is printed all the same
    assert res["errored_cells"] == [{"modality": "oracle", "snr_db": 0.0,
                                     "error": "RuntimeError: the GL context went away"}]
    assert [c["status"] for c in res["cells"]] == ["ok", "error", "not available", "not available"]
    assert "1 sweep cell failed: oracle at 0 dB" in out.err and "results.jsonl" in out.err
    # a model that is not shipped is a reported row, not a failure
    assert navir(*argv, "--modalities", "av", "--out-dir", str(tmp_path / "b")) == 0
    assert json.loads(capsys.readouterr().out)["errored_cells"] == []
