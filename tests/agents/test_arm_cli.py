"""``navir run`` end to end: sentences and a spoken clip in, the recorded arm calls out, every fault handled."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents.arm.calibration import cell_calibration, load_calibration, write_calibration
from agents.cli.args import UserError
from agents.cli.arm_run import EXIT_ARM_STOPPED, EXIT_NOT_ALL_DONE, ArmSpec, parse_arm

EVERY_VERB = ["pick up the battery", "put the battery in the box", "move the green cube into the bin", "go up",
              "rotate the mouse clockwise", "go above the blue cube"]


def navir(*argv: str) -> int:
    from agents.cli import main

    try:
        return main([str(a) for a in argv])
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code)


def _records(out: str) -> list[dict]:
    return [json.loads(line) for line in out.splitlines() if line.strip()]


def _calls(log) -> list[dict]:
    return [json.loads(line) for line in log.read_text().splitlines()]


def _motions(calls: list[dict]) -> list[dict]:
    return [c for c in calls if c["call"] in ("set_position", "set_gripper_position")]


def _sentences(*sentences: str) -> list[str]:
    return [a for s in sentences for a in ("--sentence", s)]


def test_every_verb_runs_on_the_fake_arm_with_no_violation(tmp_path, capsys):
    log = tmp_path / "calls.jsonl"
    assert navir("run", "--arm", "xarm:fake", "--execute", "--log", log, *_sentences(*EVERY_VERB)) == 0
    records = _records(capsys.readouterr().out)
    assert [r["outcome"] for r in records] == ["executed"] * len(EVERY_VERB)
    assert {r["plan"]["command"]["verb"] for r in records} == {"move", "pick", "place", "goto", "rotate"}
    assert all(r["fake_arm"]["violations"] == [] and r["checks"]["ok"] for r in records)
    steps = sum(r["plan"]["steps"] for r in records)
    assert records[-1]["fake_arm"]["motions"] == steps
    motions = _motions(_calls(log))
    assert len(motions) == steps and all(c["returned"] == 0 for c in motions)
    assert all(r["arm"] == "xarm:fake" for r in records)


def test_the_fake_arm_calls_match_the_simulated_plan(tmp_path, capsys):
    sentence = "move the yellow cube into the box"
    video = tmp_path / "episode.mp4"
    assert navir("run", "--arm", "sim", "--execute", "--out", video, "--width", "96", "--height", "96",
                 *_sentences(sentence)) == 0
    (sim,) = _records(capsys.readouterr().out)
    assert sim["outcome"] == "executed" and sim["executed"]["success"] and video.stat().st_size > 0
    log = tmp_path / "calls.jsonl"
    assert navir("run", "--arm", "xarm:fake", "--execute", "--log", log, *_sentences(sentence)) == 0
    (real,) = _records(capsys.readouterr().out)
    assert real["plan"]["plan"] == sim["plan"]["plan"]  # one plan, whichever arm carries it out
    sent = _motions(_calls(log))
    steps = sim["plan"]["plan"]
    assert len(sent) == len(steps)
    targets = []
    for call, step in zip(sent, steps):
        if step["kind"] == "move":
            k = call["kwargs"]
            pose = [k[a] for a in ("x", "y", "z", "roll", "pitch", "yaw")]
            assert pose == pytest.approx(step["pose"], abs=1e-3)
            targets.append(np.array(pose[:3]))
        else:
            assert call["call"] == "set_gripper_position" and call["args"][0] == pytest.approx(step["pulse"])
    # every control-step target of the simulated expert lies within 2 mm of the arm's straight moves
    for p in np.array(sim["plan"]["path"])[:, :3]:
        d = min(_to_segment(p, a, b) for a, b in zip(targets, targets[1:]))
        assert d <= 2.0 + 0.02, (p, d)
    # and the simulated arm, playing those calls, reached each target within 5 mm
    for index, reached in sim["executed"]["reached"].items():
        assert np.linalg.norm(np.subtract(reached[:3], steps[int(index)]["pose"][:3])) < 5.0
    assert sim["executed"]["max_error_mm"] < 5.0


def _to_segment(p, a, b) -> float:
    ab = b - a
    t = 0.0 if not ab.any() else float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


@pytest.fixture(scope="module")
def spoken(tmp_path_factory):
    """A clean clip of an unseen speaker saying a command (WAV + lip MP4), a silent WAV and a noise WAV."""
    from navir_avsr.media.io import write_video, write_wav
    from navir_avsr.media.spec import FPS, SAMPLE_RATE
    from navir_env.operator import Operator

    root = tmp_path_factory.mktemp("spoken")
    audio, frames, _ = Operator(speakers="unseen", snr_db=None)("pick up the battery", np.random.default_rng(0))
    write_wav(root / "clip.wav", audio, SAMPLE_RATE)
    write_video(root / "clip.mp4", frames, FPS)
    write_wav(root / "silent.wav", np.zeros(SAMPLE_RATE, np.float32), SAMPLE_RATE)
    rng = np.random.default_rng(1)
    write_wav(root / "noise.wav", (0.3 * rng.standard_normal(2 * SAMPLE_RATE)).astype(np.float32), SAMPLE_RATE)
    return root


def test_a_spoken_clip_goes_in_and_the_arm_calls_come_out(spoken, tmp_path, capsys):
    log = tmp_path / "calls.jsonl"
    assert navir("run", "--arm", "xarm:fake", "--execute", "--from", spoken / "clip.wav", "--video",
                 spoken / "clip.mp4", "--model", "av", "--log", log) == 0
    (r,) = _records(capsys.readouterr().out)
    assert r["heard"]["sentence"] == "pick up the battery" and r["heard"]["reliable"]
    assert r["outcome"] == "executed" and r["fake_arm"]["violations"] == []
    sent = _motions(_calls(log))
    assert len(sent) == r["plan"]["steps"] == len(r["plan"]["plan"])
    closed = [c for c in sent if c["call"] == "set_gripper_position" and c["args"][0] == 0.0]
    assert len(closed) == 1  # the grasp
    targets = [np.array([c["kwargs"][a] for a in "xyz"]) for c in sent if c["call"] == "set_position"]
    for p in np.array(r["plan"]["path"])[:, :3]:  # the simulated expert's targets, within 2 mm of the calls
        assert min(_to_segment(p, a, b) for a, b in zip(targets, targets[1:])) <= 2.0 + 0.02
    # the same plan as the typed command's: what was heard decides, not where it came from
    assert navir("run", "--arm", "xarm:fake", *_sentences("pick up the battery")) == 0
    (typed,) = _records(capsys.readouterr().out)
    assert typed["plan"]["plan"] == r["plan"]["plan"] and typed["outcome"] == "planned"


def test_silence_and_noise_move_nothing(spoken, tmp_path, capsys):
    log = tmp_path / "calls.jsonl"
    rc = navir("run", "--arm", "xarm:fake", "--execute", "--model", "audio", "--log", log,
               "--from", spoken / "silent.wav", "--from", spoken / "noise.wav", "--from", spoken / "clip.wav")
    captured = capsys.readouterr()
    records = _records(captured.out)
    assert rc == EXIT_NOT_ALL_DONE
    assert [r["outcome"] for r in records[:2]] == ["not understood", "unreliable"]
    assert "silent" in records[0]["reason"] and "confirmation" in records[1]["reason"]
    assert "stdin is not a terminal" in captured.err
    assert records[2]["heard"]["sentence"] == "pick up the battery" and records[2]["outcome"] == "executed"
    assert len(_motions(_calls(log))) == records[2]["plan"]["steps"]  # only the clear command moved the arm


def test_a_target_outside_the_workspace_is_refused(tmp_path, capsys):
    d = cell_calibration().to_dict()
    d["workspace"]["upper"][1] = 140.0  # the green cube stands at y = 150 mm
    path = tmp_path / "tight.json"
    path.write_text(json.dumps(d))
    log = tmp_path / "calls.jsonl"
    rc = navir("run", "--arm", "xarm:fake", "--execute", "--calibration", path, "--log", log,
               *_sentences("pick up the green cube", "go home"))
    captured = capsys.readouterr()
    refused, home = _records(captured.out)
    assert rc == EXIT_NOT_ALL_DONE
    assert refused["outcome"] == "refused" and "outside the workspace box (y" in refused["reason"]
    v = refused["checks"]["violations"][0]
    assert v["kind"] == "workspace" and refused["plan"]["plan"][v["step"]]["pose"][1] > 140.0
    assert refused["fake_arm"]["motions"] == 0 and "violation at step" in captured.err
    assert home["outcome"] == "executed"
    assert len(_motions(_calls(log))) == home["plan"]["steps"]


def test_dry_run_is_the_default_and_prints_the_plan(tmp_path, capsys):
    assert navir("run", "--arm", "xarm:fake", *_sentences("go home")) == 0
    captured = capsys.readouterr()
    (r,) = _records(captured.out)
    assert r["outcome"] == "planned" and r["arm"] == "xarm:fake (dry run)" and "fake_arm" not in r
    assert "plan for (goto, home)" in captured.err
    assert "move  x" in captured.err and "checks passed" in captured.err
    # a real arm's dry run needs its calibration, but neither the SDK nor the arm
    cal = write_calibration(tmp_path / "cell.json")
    assert navir("run", "--arm", "xarm:192.0.2.1", "--calibration", cal, *_sentences("go up")) == 0
    (r,) = _records(capsys.readouterr().out)
    assert r["outcome"] == "planned" and r["arm"] == "xarm:192.0.2.1 (dry run)"


def test_a_real_arm_never_runs_without_its_calibration(no_work, tmp_path, capsys):
    assert navir("run", "--arm", "xarm:192.0.2.1", "--execute", *_sentences("go home")) == 2
    err = capsys.readouterr().err
    assert "needs --calibration" in err and "--write-calibration" in err
    assert navir("run", "--arm", "xarm:192.0.2.1", "--execute", "--calibration", tmp_path / "cell.json",
                 *_sentences("go home")) == 2
    assert "no calibration file" in capsys.readouterr().err


def test_write_calibration_never_overwrites(tmp_path, capsys):
    path = tmp_path / "cell.json"
    assert navir("run", "--write-calibration", path) == 0
    assert load_calibration(path) == cell_calibration()
    path.write_text("{}")
    assert navir("run", "--write-calibration", path) == 2
    assert "exists" in capsys.readouterr().err and path.read_text() == "{}"


@pytest.mark.parametrize("box, needle", [
    ({"lower": [-1e12] * 3, "upper": [1e12] * 3}, "workspace.lower[0]: -1e+12 mm is beyond the xArm 6's reach"),
    ({"lower": [120.0, -550.0, -50.0], "upper": [700.0, 550.0, 620.0]}, "workspace.lower[2]: -50 mm puts the box's "
                                                                         "floor 50 mm below the table top"),
])
def test_a_calibration_past_the_arm_or_under_the_table_is_refused_before_the_arm_opens(tmp_path, capsys, box, needle):
    cal = cell_calibration().to_dict()
    cal["workspace"] = box
    path = tmp_path / "cell.json"
    path.write_text(json.dumps(cal))
    log = tmp_path / "calls.jsonl"
    assert navir("run", "--arm", "xarm:fake", "--execute", "--calibration", path, "--log", log,
                 "--sentence", "pick up the battery") == 2
    captured = capsys.readouterr()
    assert needle in captured.err and captured.out == ""
    assert not log.exists() or _motions(_calls(log)) == []


def test_an_sdk_error_stops_the_arm_and_exits_non_zero(tmp_path, capsys):
    log = tmp_path / "calls.jsonl"
    rc = navir("run", "--arm", "xarm:fake,fail=set_position:4", "--execute", "--log", log,
               *_sentences("move the yellow cube into the box", "go home"))
    captured = capsys.readouterr()
    assert rc == EXIT_ARM_STOPPED
    (r,) = _records(captured.out)  # the run ended at the fault: "go home" was never planned
    assert r["outcome"] == "arm stopped" and r["executed"]["stopped"]
    assert "the arm was stopped: step" in captured.err and "C31 collision" in captured.err
    assert "emergency_stop() sent" in captured.err
    calls = _calls(log)
    assert calls[-2]["call"] == "emergency_stop" and calls[-1]["call"] == "disconnect"
    assert [c["call"] for c in calls].count("set_position") == 4
    rc = navir("run", "--arm", "xarm:fake,drop=set_gripper_position:2", "--execute", *_sentences("go home",
                                                                                                 "grab the mouse"))
    assert rc == EXIT_ARM_STOPPED and "connection is down" in capsys.readouterr().err


@pytest.mark.parametrize("argv, needle", [
    (["--arm", "robot", "--sentence", "go home"], "--arm: expected sim, xarm:HOST or xarm:fake"),
    (["--arm", "xarm:fake,fail=set_position", "--sentence", "go home"], "xarm:fake options"),
    (["--arm", "xarm:10.0.0.2,fail=x:1", "--sentence", "go home"], "only xarm:fake takes options"),
    # a rehearsal that could never fire: a misspelt or unknown method, a second fault of one kind
    (["--arm", "xarm:fake,fail=set_postion:1", "--execute", "--sentence", "go home"],
     "no method 'set_postion' (did you mean 'set_position'?); its methods are connect, disconnect"),
    (["--arm", "xarm:fake,raise=teleport:1", "--execute", "--sentence", "go home"], "set_gripper_position"),
    (["--arm", "xarm:fake,fail=set_position:1,fail=set_position:2", "--execute", "--sentence", "go home"],
     "takes fail= once"),
    ([], "give the commands"),
    (["--sentence", "go home", "--from", "a.wav"], "not both"),
    (["--from", "missing.wav"], "no such file"),
    (["--arm", "xarm:fake", "--execute", "--out", "x.mp4", "--sentence", "go home"], "--out is for --arm sim"),
    (["--out", "x.mp4", "--sentence", "go home"], "add --execute"),
    (["--log", "x.jsonl", "--sentence", "go home"], "--log records the SDK calls"),
    (["--execute", "--out", "x.avi", "--sentence", "go home"], "should end in .mp4"),
    (["--camera", "side", "--sentence", "go home"], "unknown camera"),
    (["--dry-run", "--execute", "--sentence", "go home"], "not allowed with argument"),
])
def test_bad_options_exit_2_before_any_work(no_work, tmp_path, monkeypatch, capsys, argv, needle):
    monkeypatch.chdir(tmp_path)
    assert navir("run", *argv) == 2
    assert needle in capsys.readouterr().err


def test_arm_spec():
    assert parse_arm("sim") == ArmSpec("sim")
    assert parse_arm("xarm:192.168.1.185") == ArmSpec("xarm", host="192.168.1.185")
    fake = parse_arm("xarm:fake,fail=set_position:3,drop=get_position:1")
    assert fake.kind == "fake" and fake.faults == {"fail": ("set_position", 3), "drop": ("get_position", 1)}
    assert fake.label == "xarm:fake"
    with pytest.raises(UserError):
        parse_arm("xarm:")
