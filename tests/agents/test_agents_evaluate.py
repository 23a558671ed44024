"""agents.evaluate: summary arithmetic, parallel workers, crash recording, fail-fast validation."""

from __future__ import annotations

import json

import pytest

from agents import evaluate as ev
from agents import factory
from agents.scripted import ScriptedExpert
from navir_avsr.lang.grammar import COMMANDS


class CrashOnPick(ScriptedExpert):
    """A policy that raises on every 'pick' episode (module level, so spawn workers can unpickle it)."""

    def act(self, obs):
        if self._decode(obs).verb == "pick":
            raise RuntimeError("boom: injected fault")
        return super().act(obs)


SUMMARY_KEYS = {"episodes", "command_accuracy", "success_rate", "success_given_correct_decode", "per_verb",
                "failures", "errors", "mean_episode_wall_s", "p95_episode_wall_s", "mujoco_version", "model",
                "modality", "coverage"}


def _rec(i, verb, decoded_correct, success, error=None):
    return {"index": i, "seed": 100 + i, "verb": verb, "decoded_correct": decoded_correct, "success": success,
            "error": error, "wall_s": 0.1 * (i + 1), "steps": 10}


def test_summary_arithmetic():
    records = [
        _rec(0, "pick", True, True),
        _rec(1, "pick", True, False),
        _rec(2, "pick", False, False),
        _rec(3, "goto", False, True),  # a lucky wrong decode
        _rec(4, "goto", True, True),
        _rec(5, "goto", None, False, error="RuntimeError: x"),  # crashed before decoding
    ]
    s = ev.summarize(records)
    assert s["episodes"] == 6 and s["errors"] == 1
    assert s["success_rate"] == pytest.approx(3 / 6)
    assert s["command_accuracy"] == pytest.approx(3 / 5)
    assert s["success_given_correct_decode"] == pytest.approx(2 / 3)
    assert s["success_given_wrong_decode"] == pytest.approx(1 / 2)
    assert s["per_verb"]["pick"]["success_rate"] == pytest.approx(1 / 3)
    assert s["per_verb"]["goto"]["command_accuracy"] == pytest.approx(1 / 2)
    assert s["per_verb"]["goto"]["success_given_correct_decode"] == 1.0
    assert [f["seed"] for f in s["failures"]] == [101, 102, 105]
    assert s["mean_episode_wall_s"] == pytest.approx(0.3)  # crashed episode's time left out


def test_tiny_run_one_worker(tmp_path):
    out = tmp_path / "eps.jsonl"
    s = ev.evaluate(4, verbs=("goto",), workers=1, seed=7, progress=False, out_jsonl=out)
    assert SUMMARY_KEYS <= set(s)
    assert s["episodes"] == 4 and s["model"] == "oracle" and s["command_accuracy"] == 1.0
    assert s["success_rate"] == s["success_given_correct_decode"] == s["per_verb"]["goto"]["success_rate"]
    assert s["success_rate"] == pytest.approx(s["successes"] / 4)
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert sorted(r["seed"] for r in lines) == [7, 8, 9, 10]
    goto = [c for c in COMMANDS if c.verb == "goto"]
    assert [r["command"] for r in sorted(lines, key=lambda r: r["index"])] == [c.to_dict() for c in goto[:4]]


@pytest.mark.slow
def test_two_workers_match_one_and_survive_a_crash(tmp_path):
    """Same seeds -> same outcomes on a spawn pool; injected crashes are recorded, the rest still run."""
    kw = dict(verbs=("pick", "goto"), seed=3, progress=False)
    one = ev.evaluate(8, workers=1, policy=CrashOnPick, **kw)
    out = tmp_path / "two.jsonl"
    two = ev.evaluate(8, workers=2, policy=CrashOnPick, out_jsonl=out, **kw)
    assert SUMMARY_KEYS <= set(two) and two["workers"] == 2
    for key in ("episodes", "successes", "success_rate", "command_accuracy", "errors", "per_verb"):
        assert one[key] == two[key], key
    # Verbs alternate pick, goto, pick, ...: the 4 pick episodes crash, the 4 goto episodes succeed
    assert two["errors"] == 4 and two["per_verb"]["pick"]["success_rate"] == 0.0
    assert two["per_verb"]["goto"]["success_rate"] == 1.0
    crashed = [f for f in two["failures"] if f["error"]]
    assert {f["seed"] for f in crashed} == {3, 5, 7, 9}
    assert all("boom: injected fault" in f["reason"] for f in crashed)
    assert len(out.read_text().splitlines()) == 8


def test_crash_recorded_in_process():
    rec = ev.run_episode({}, seed=1, policy=CrashOnPick, command=COMMANDS[12])
    assert rec["verb"] == "pick" and rec["success"] is False and rec["seed"] == 1
    assert rec["error"].startswith("RuntimeError: boom")


def test_episodes_trim_the_heap_every_trim_every(monkeypatch):
    calls = []
    monkeypatch.setattr(ev, "TRIM_EVERY", 2)
    monkeypatch.setattr(ev, "_episodes_run", 0)
    monkeypatch.setattr(ev, "trim_heap", lambda: calls.append(1) or True)
    for seed in range(5):  # crashing episodes count too: a long run of faults must not creep either
        ev.run_episode({}, seed=seed, policy=CrashOnPick, command=COMMANDS[12])
    assert len(calls) == 2


def test_trim_heap_reports_whether_it_ran():
    import platform

    from navir_avsr.runtime.workers import trim_heap

    ran = trim_heap()
    assert isinstance(ran, bool)
    if platform.libc_ver()[0] == "glibc":
        assert ran
    assert trim_heap() == ran  # the library is looked up once


@pytest.mark.parametrize("kwargs,match", [
    (dict(n_episodes=0), "n_episodes"),
    (dict(n_episodes=-3), "n_episodes"),
    (dict(n_episodes=2.5), "n_episodes"),
    (dict(n_episodes=True), "n_episodes"),
    (dict(n_episodes=2, workers=0), "workers"),
    (dict(n_episodes=2, modality="lidar"), "unknown modality"),
    (dict(n_episodes=2, policy="sb3-maybe"), "unknown policy"),
    (dict(n_episodes=2, verbs=("fly",)), "unknown verbs"),
    (dict(n_episodes=2, speakers="martians"), "unknown speakers"),
    (dict(n_episodes=2, snr_db=-10, noise="/no/such/noise.wav"), "noise|such"),
])
def test_bad_input_rejected_before_work(tmp_path, kwargs, match):
    out = tmp_path / "never.jsonl"
    n = kwargs.pop("n_episodes")
    with pytest.raises(ValueError, match=match):
        ev.evaluate(n, progress=False, out_jsonl=out, **kwargs)
    assert not out.exists(), "work started before validation"


@pytest.mark.parametrize("modality", ["av", "audio", "video"])
def test_decoded_modalities_say_the_model_is_missing(tmp_path, modality, monkeypatch):
    # Whether or not this model ships, point the lookup at a file that does not exist.
    monkeypatch.setattr(factory, "shipped_model_file", lambda m: tmp_path / f"{m}.pt")
    out = tmp_path / "never.jsonl"
    with pytest.raises(ev.ModelUnavailableError, match=f"the shipped {modality} model is not available yet"):
        ev.evaluate(3, modality=modality, progress=False, out_jsonl=out)
    assert not out.exists()
    with pytest.raises(ev.ModelUnavailableError):
        ev.recognizer_factory(modality)
    assert ev.recognizer_factory("oracle") is None


class DieOnBattery(ScriptedExpert):
    """Kills its worker process outright on 'pick up the battery' (like a segfault in native code)."""

    def act(self, obs):
        c = self._decode(obs)
        if c.verb == "pick" and c.object == "battery":
            import os

            os._exit(3)
        return super().act(obs)


@pytest.mark.slow
def test_a_dying_worker_costs_only_its_episode():
    # pick and goto alternate; the battery is the 6th pick command, so episode 10.
    s = ev.evaluate(12, workers=2, verbs=("pick", "goto"), seed=0, progress=False, policy=DieOnBattery)
    assert s["episodes"] == 12 and s["errors"] == 1
    (dead,) = [f for f in s["failures"] if f["error"]]
    assert dead["command"] == {"verb": "pick", "object": "battery", "location": None}
    assert "worker process died" in dead["reason"] and dead["seed"] == 10
    assert s["successes"] == 11


def test_decoded_modality_plugs_in_through_recognizer_factory(monkeypatch, tmp_path):
    """A recognizer that always hears 'go home': only the goto-home episode is decoded right."""
    heard = []

    def fake_factory(modality):
        assert modality == "audio"
        return lambda audio, frames: heard.append(len(audio)) or "go home"

    monkeypatch.setattr(factory, "recognizer_factory", fake_factory)
    ev._ENV_CACHE.clear()
    goto = [c for c in COMMANDS if c.verb == "goto"]
    s = ev.evaluate(len(goto), modality="audio", verbs=("goto",), workers=1, progress=False,
                    out_jsonl=tmp_path / "e.jsonl")
    ev._ENV_CACHE.clear()
    assert len(heard) == len(goto) and min(heard) > 0  # the recognizer got each episode's clip
    home = [r for r in map(json.loads, (tmp_path / "e.jsonl").read_text().splitlines())
            if r["command"]["location"] == "home"]
    assert len(home) == 1 and home[0]["decoded_correct"] and home[0]["success"]
    assert s["command_accuracy"] == pytest.approx(1 / len(goto))
    assert s["success_given_correct_decode"] == 1.0
    assert s["success_rate"] == pytest.approx(s["successes"] / len(goto))
    assert s["success_given_wrong_decode"] == pytest.approx((s["successes"] - 1) / (len(goto) - 1))
    assert "command_accuracy_note" not in s and s["model"].startswith("audio")
