"""``navir eval`` (single runs and --sweep) through the ``navir`` command."""

from __future__ import annotations

import json

import pytest

from agents import evaluate as ev
from agents import factory, sweep
from agents.scripted import ScriptedExpert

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
    real = factory.shipped_model_file
    monkeypatch.setattr(factory, "shipped_model_file",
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
    assert list(s["versions"]) == ["navir", "mujoco", "gymnasium", "numpy", "model"]  # the fields eval records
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
    png = (out / "success_vs_snr.png").read_bytes()
    assert png.startswith(b"\x89PNG") and result["plot"] == str(out / "success_vs_snr.png")
    versions = json.loads((out / "versions.json").read_text())
    assert list(versions) == ["settings", "navir", "mujoco", "gymnasium", "numpy", "python", "models"]
    settings = versions["settings"]
    assert sweep.plot_success(rows, tmp_path / "again.png", settings).read_bytes() == png
    (ax,) = sweep.success_figure(rows, settings).axes
    oracle = ax.get_lines()[0]
    assert oracle.get_label() == "oracle (true command)"
    assert list(oracle.get_xdata()) == [-10.0, 0.0]
    assert list(oracle.get_ydata()) == [100 * r["success_rate"] for r in rows[:2]]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["oracle (true command)", "av: model not available"]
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
    assert sweep.wilson(0, 0) == (0.0, 1.0)  # no episode: nothing known
    with pytest.raises(ValueError):
        sweep.wilson(11, 10)


@pytest.mark.parametrize("k, n", [(0, 1), (1, 1), (3, 7), (29, 30), (15, 40), (250, 500)])
def test_wilson_is_the_score_interval_of_z(k, n):
    """The Wilson bounds, from the formula (Wilson 1927), for z = 1.96 and another z."""
    import math

    for z in (1.96, 2.5):
        p = k / n
        d = 1 + z * z / n
        c = (p + z * z / (2 * n)) / d
        h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
        lo, hi = sweep.wilson(k, n, z)
        assert type(lo) is float and type(hi) is float
        assert abs(lo - max(0.0, c - h)) < 1e-12 and abs(hi - min(1.0, c + h)) < 1e-12


def _cells(modality, rates, episodes=40, status="ok"):
    return [{"modality": modality, "snr_db": snr, "status": status, "episodes": episodes if status == "ok" else 0,
             **({"success_rate": r, "successes": round(r * episodes)} if status == "ok" else {})}
            for snr, r in rates]


def test_success_figure_plots_rates_and_wilson_intervals():
    settings = {"snrs": [-10.0, 0.0, 10.0], "modalities": ["av", "audio", "video", "oracle"], "speakers": "unseen",
                "noise": "machinery", "episodes": 40, "reverb": 0.6, "video_degrade": None}
    # av given out of SNR order; audio as rows written before "successes" existed (rate x episodes).
    av = _cells("av", [(10.0, 1.0), (-10.0, 0.95), (0.0, 0.975)])
    audio = [{k: v for k, v in c.items() if k != "successes"} for c in _cells("audio", [(-10.0, 0.25), (0.0, 0.5)])]
    cells = av + audio + _cells("video", [(-10.0, None)], status="not available") + _cells(
        "oracle", [(-10.0, 1.0), (0.0, 1.0), (10.0, 1.0)])
    fig = sweep.success_figure(cells, settings)
    (ax,) = fig.axes
    lines = {line.get_label(): line for line in ax.get_lines() if not line.get_label().startswith("_")}
    assert list(lines) == ["av", "audio", "video: model not available", "oracle (true command)"]
    assert list(lines["av"].get_xdata()) == [-10.0, 0.0, 10.0] and list(lines["av"].get_ydata()) == [95.0, 97.5, 100.0]
    assert list(lines["audio"].get_ydata()) == [25.0, 50.0]
    assert len(lines["video: model not available"].get_xdata()) == 0  # a legend entry, nothing drawn
    assert lines["oracle (true command)"].get_linestyle() == "--" and lines["av"].get_linestyle() == "-"
    bars = list(ax.containers)
    assert len(bars) == 3  # av, audio, oracle: the Wilson bars
    for container, rates in zip(bars, ([0.95, 0.975, 1.0], [0.25, 0.5], [1.0, 1.0, 1.0])):
        segments = container.lines[2][0].get_segments()
        assert len(segments) == len(rates)
        for seg, r in zip(segments, rates):
            lo, hi = sweep.wilson(round(r * 40), 40)
            assert seg[0][1] == pytest.approx(100 * lo, abs=1e-9) and seg[1][1] == pytest.approx(100 * hi, abs=1e-9)
    assert ax.get_title(loc="left") == ("Closed-loop success vs SNR (unseen speakers, machinery noise, RT60 0.6 s, "
                                         "40 episodes/point)")
    assert ax.get_xlabel() == "SNR (dB)" and ax.get_ylabel() == "success rate (%)"
    assert list(ax.get_xticks()) == [-10.0, 0.0, 10.0]
    texts = {t.get_text(): t.get_color() for t in ax.get_legend().get_texts()}
    assert texts["video: model not available"] != texts["av"]  # greyed out
    assert any(t.get_text() == "bars: 95% Wilson intervals" for t in fig.texts)
    pending = sweep.success_figure(_cells("av", [(-10.0, None)], status="error"),
                                   {**settings, "modalities": ["av", "audio"]}).axes[0]
    assert [t.get_text() for t in pending.get_legend().get_texts()] == ["av: error", "audio: pending"]


def test_plot_success_writes_the_same_png_for_the_same_cells(tmp_path):
    settings = {"snrs": [-5.0], "modalities": ["av"], "speakers": "unseen", "noise": "machinery", "episodes": 10}
    cells = _cells("av", [(-5.0, 0.7)], episodes=10)
    p = sweep.plot_success(cells, tmp_path / "a.png", settings)
    assert p == tmp_path / "a.png" and sorted(x.name for x in tmp_path.iterdir()) == ["a.png"]  # no temporary left
    data = p.read_bytes()
    assert data.startswith(b"\x89PNG") and b"Software" not in data
    assert sweep.plot_success(cells, tmp_path / "b.png", settings).read_bytes() == data
    other = _cells("av", [(-5.0, 0.6)], episodes=10)
    assert sweep.plot_success(other, tmp_path / "c.png", settings).read_bytes() != data


def test_decoded_modality_runs_once_a_model_is_shipped(tmp_path, monkeypatch, capsys):
    """No code change when navir_avsr/models/av.pt appears: an (untrained, tiny) av model stands in for it."""
    pytest.importorskip("torch")
    import navir_avsr.model.recognizer as recognizer
    from tests.avsr_helpers import tiny_model_file

    models = tmp_path / "models"
    models.mkdir()
    tiny_model_file(models / "av.pt", "av")
    monkeypatch.setattr(recognizer, "models_dir", lambda: models)
    monkeypatch.setattr(factory, "shipped_model_file", lambda m: models / f"{m}.pt")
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


class CrashOnPick(ScriptedExpert):
    """The scripted expert, raising on every 'pick' episode (verbs alternate, so half of a pick,goto run)."""

    def act(self, obs):
        if self._decode(obs).verb == "pick":
            raise RuntimeError("boom: injected fault")
        return super().act(obs)


def test_crashed_episodes_fail_the_run_past_max_crash_rate(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(ev.POLICIES, "crash-on-pick", CrashOnPick)
    base = ["eval", "--modality", "oracle", "--policy", "crash-on-pick", "--verbs", "pick,goto", "--episodes", "4",
            "--no-progress"]
    assert navir(*base, "--json") == 1
    out = capsys.readouterr()
    s = json.loads(out.out)  # the summary is printed all the same
    assert s["episodes"] == 4 and s["errors"] == 2 and s["crash_rate"] == 0.5
    assert "2 of 4 episodes crashed (50.0 %)" in out.err and "--max-crash-rate 0" in out.err
    assert navir(*base, "--max-crash-rate", "0.5") == 0  # at the threshold: passes
    assert "crashed 2 (50.0 %)" in capsys.readouterr().out
    assert navir(*base, "--max-crash-rate", "1.5") == 2
    assert "--max-crash-rate" in capsys.readouterr().err
    # --sweep judges the episodes of all cells together: 2 cells x 2 episodes, 1 crash each
    sweep_argv = ["eval", "--sweep", "--modalities", "oracle", "--snr-db", "-10,0", "--policy", "crash-on-pick",
                  "--verbs", "pick,goto", "--episodes", "2", "--out-dir", str(tmp_path / "r"), "--json",
                  "--no-progress"]
    assert navir(*sweep_argv) == 1
    out = capsys.readouterr()
    res = json.loads(out.out)
    assert (res["episodes"], res["errors"], res["crash_rate"]) == (4, 2, 0.5)
    assert [c["errors"] for c in res["cells"]] == [1, 1]
    assert "2 of 4 episodes (all cells) crashed" in out.err
    assert navir(*sweep_argv, "--resume", "--max-crash-rate", "0.5") == 0


TIMING = {"wall_s", "env_build_s", "finished_unix"}
SUMMARY_TIMING = {"total_wall_s", "mean_episode_wall_s", "p95_episode_wall_s", "max_episode_wall_s", "jsonl"}


def _episodes(path):
    return sorted(({k: v for k, v in json.loads(line).items() if k not in TIMING}
                   for line in path.read_text().splitlines()), key=lambda r: r["index"])


def test_eval_resume_completes_a_cut_run_to_the_uninterrupted_result(tmp_path, capsys):
    base = ["eval", "--modality", "oracle", "--verbs", "pick,goto", "--episodes", "6", "--seed", "11", "--json",
            "--no-progress"]
    full = tmp_path / "full.jsonl"
    assert navir(*base, "--out", str(full)) == 0
    uninterrupted = json.loads(capsys.readouterr().out)
    lines = full.read_bytes().splitlines(keepends=True)
    cut = tmp_path / "cut.jsonl"  # killed after 2 episodes, in the middle of writing the third
    cut.write_bytes(b"".join(lines[:2]) + lines[2][: len(lines[2]) // 2])

    assert navir(*base, "--out", str(cut), "--resume") == 0
    out = capsys.readouterr()
    resumed = json.loads(out.out)
    assert "2 of 6 episodes kept" in out.err
    assert cut.read_bytes().splitlines(keepends=True)[:2] == lines[:2]  # kept as they were, torn line gone
    assert _episodes(cut) == _episodes(full)
    assert {k: v for k, v in resumed.items() if k not in SUMMARY_TIMING} == \
        {k: v for k, v in uninterrupted.items() if k not in SUMMARY_TIMING}

    assert navir(*base, "--out", str(full), "--resume") == 0  # nothing left to run
    capsys.readouterr()
    assert full.read_bytes() == b"".join(lines)

    # another run's file is refused before any episode, and left as it was
    for argv, needle in ((["--seed", "12"], "seed 11"), (["--snr-db", "0"], "snr_db -10"),
                         (["--episodes", "8"], "episodes 6"), (["--verbs", "goto"], "verbs ['pick', 'goto']")):
        assert navir(*base, *argv, "--out", str(full), "--resume") == 2, argv
        err = capsys.readouterr().err
        assert "cannot resume" in err and needle in err, (argv, err)
    assert full.read_bytes() == b"".join(lines)
    assert navir(*base, "--resume") == 2
    assert "--resume needs --out" in capsys.readouterr().err
