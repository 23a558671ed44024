"""``navir run --listen`` / ``--listen-from``: commands heard live, carried out on the fake xArm.

The stream: three spoken commands of unseen speakers (synthesised, lip video at 25 fps) joined
with pauses of room hiss, played as live (``--listen-from``) or through fakes of sounddevice and
cv2 (``--listen``, tests/record_fakes.py). What is checked: the commands heard are the ones
said, and the arm calls they make are those of the same typed sentences, without a violation;
nothing unsure moves the arm without the operator's yes on a terminal; the stream's notices are
event lines; a lost microphone, a missing one and Ctrl-C end the run as docs/arm.md says.
"""

from __future__ import annotations

import io
import json
import re
import sys

import numpy as np
import pytest

from agents.cli.arm_run import EXIT_ARM_STOPPED, EXIT_NOT_ALL_DONE
from navir_avsr.lang.grammar import parse
from navir_avsr.model.recognizer import shipped_models
from tests.record_fakes import FakeSoundDevice, FakeVideoCapture

#: Said in this order they can all be carried out (the battery is picked up before it is put away), and
#: each comes out of the shipped av and audio models as a sure decode, said by these unseen speakers.
SENTENCES = ("pick up the battery", "put the battery in the box", "go home")
SPEAKERS = (4, 5, 3)  # indices in speaker_pool("unseen", 6)
COMMANDS = [parse(s).to_dict() for s in SENTENCES]  # what must be heard (a phrasing of the grammar may differ)
PAUSE_FRAMES = 20  # 0.8 s of room between the commands

needs_av = pytest.mark.skipif("av" not in shipped_models(), reason="the av model is not shipped here")


def navir(*argv) -> int:
    from agents.cli import main

    try:
        return main([str(a) for a in argv])
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code)


def _lines(out: str) -> tuple[list[dict], list[dict]]:
    """The command records and the event lines of navir run's stdout."""
    lines = [json.loads(line) for line in out.splitlines() if line.strip()]
    return [d for d in lines if "outcome" in d], [d for d in lines if "event" in d]


def _motions(log) -> list[dict]:
    calls = [json.loads(line) for line in log.read_text().splitlines()]
    return [c for c in calls if c["call"] in ("set_position", "set_gripper_position")]


def _calls(log) -> list[str]:
    return [json.loads(line)["call"] for line in log.read_text().splitlines()]


@pytest.fixture(scope="module")
def stream(tmp_path_factory):
    """``stream.wav`` + ``stream.mp4`` of :data:`SENTENCES`, and where each clip lies in it (seconds)."""
    from navir_avsr.media.io import write_video, write_wav
    from navir_avsr.media.spec import FPS, SAMPLE_RATE
    from navir_avsr.speech.speakers import speaker_pool
    from navir_avsr.speech.synth import speak

    root = tmp_path_factory.mktemp("arm-listen")
    speakers = speaker_pool("unseen", 6)
    clips = [speak(s, speakers[i]) for s, i in zip(SENTENCES, SPEAKERS)]
    spf = int(SAMPLE_RATE / FPS)  # every piece spans whole frames, so sound and picture stay together
    audio, frames, spans = [], [], []

    def add(a: np.ndarray, f: np.ndarray) -> None:
        n = len(f) * spf
        hiss = 1e-3 * np.random.default_rng(len(audio)).standard_normal(n)
        audio.append((np.pad(a, (0, max(0, n - len(a))))[:n] + hiss).astype(np.float32))
        frames.append(f)

    rest = np.repeat(clips[0].frames[:1], PAUSE_FRAMES, axis=0)  # a still mouth between the commands
    for c in clips:
        add(np.zeros(0, np.float32), rest)
        start = sum(map(len, audio)) / SAMPLE_RATE
        add(c.audio, c.frames)
        spans.append((start, sum(map(len, audio)) / SAMPLE_RATE))
    add(np.zeros(0, np.float32), rest)
    write_wav(root / "stream.wav", np.concatenate(audio), SAMPLE_RATE)
    write_video(root / "stream.mp4", np.concatenate(frames), FPS)
    return root, spans, sum(map(len, audio)) / SAMPLE_RATE


def _heard_at(record: dict) -> tuple[float, float]:
    t0, t1 = re.fullmatch(r"live (\S+)-(\S+) s", record["heard"]["source"]).groups()
    return float(t0), float(t1)


@needs_av
def test_commands_heard_in_a_stream_move_the_arm_as_the_typed_ones(stream, tmp_path, capsys):
    root, spans, _ = stream
    log, typed_log = tmp_path / "live.jsonl", tmp_path / "typed.jsonl"
    assert navir("run", "--arm", "xarm:fake", "--execute", "--log", log,
                 "--listen-from", root / "stream.wav", "--listen-video", root / "stream.mp4") == 0
    captured = capsys.readouterr()
    records, events = _lines(captured.out)
    assert [r["heard"]["command"] for r in records] == COMMANDS
    assert all(r["heard"]["reliable"] and r["outcome"] == "executed" for r in records)
    assert all(r["checks"]["ok"] and r["fake_arm"]["violations"] == [] for r in records)
    for r, (start, end) in zip(records, spans):  # each heard where it was said
        t0, t1 = _heard_at(r)
        assert start <= t0 < t1 <= end
    assert events == [] and "listening to" in captured.err and "3 executed" in captured.err

    assert navir("run", "--arm", "xarm:fake", "--execute", "--log", typed_log,
                 *[a for s in SENTENCES for a in ("--sentence", s)]) == 0
    typed, _ = _lines(capsys.readouterr().out)
    assert [r["plan"]["plan"] for r in records] == [r["plan"]["plan"] for r in typed]
    live_calls, typed_calls = _motions(log), _motions(typed_log)
    assert len(live_calls) == len(typed_calls) == sum(r["plan"]["steps"] for r in records)
    for a, b in zip(live_calls, typed_calls):
        assert a["call"] == b["call"] and a["returned"] == b["returned"] == 0
        assert a["args"] == pytest.approx(b["args"], abs=1e-6)
        assert {k: v for k, v in a["kwargs"].items() if k != "timeout"} == pytest.approx(
            {k: v for k, v in b["kwargs"].items() if k != "timeout"}, abs=1e-6)


@needs_av
def test_an_unsure_command_moves_nothing_unless_the_operator_says_yes(stream, tmp_path, monkeypatch, capsys):
    # A camera that does not see the face (--crop face on lip crops: no face is ever found) makes
    # every command one to confirm, whatever the decoder thinks.
    root, _, _ = stream
    argv = ["run", "--arm", "xarm:fake", "--execute", "--listen-from", root / "stream.wav", "--listen-video",
            root / "stream.mp4", "--crop", "face"]
    log = tmp_path / "calls.jsonl"
    assert navir(*argv, "--log", log) == EXIT_NOT_ALL_DONE
    captured = capsys.readouterr()
    records, events = _lines(captured.out)
    assert [r["outcome"] for r in records] == ["unreliable"] * 3
    assert all("face was seen in 0 %" in r["heard"]["note"] for r in records)
    assert _motions(log) == [] and records[-1]["fake_arm"]["motions"] == 0
    assert captured.err.count("stdin is not a terminal") == 3
    assert [e["event"] for e in events] == ["no face"]  # a notice is an event line, and the loop went on
    assert "no face: the face is not in the picture" in captured.err

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr(sys, "stdin", Terminal("y\nno\n\n"))  # yes to the first, no to the second, Enter
    log = tmp_path / "asked.jsonl"
    assert navir(*argv, "--log", log) == EXIT_NOT_ALL_DONE
    captured = capsys.readouterr()
    records, _ = _lines(captured.out)
    assert [r["outcome"] for r in records] == ["executed", "unreliable", "unreliable"]
    assert len(_motions(log)) == records[0]["plan"]["steps"]
    assert captured.err.count("Carry it out? [y/N]") == 3


@needs_av
def test_ctrl_c_while_listening_ends_the_run_with_the_arm_at_rest(stream, tmp_path, monkeypatch, capsys):
    from navir_avsr.live import FileSource
    from navir_avsr.live.stream import AudioChunk

    root, spans, _ = stream
    played = FileSource.__iter__

    def interrupted(self):  # the operator presses Ctrl-C while the second command is being said
        for item in played(self):
            if isinstance(item, AudioChunk) and item.t > spans[1][0]:
                raise KeyboardInterrupt
            yield item

    monkeypatch.setattr(FileSource, "__iter__", interrupted)
    log = tmp_path / "calls.jsonl"
    assert navir("run", "--arm", "xarm:fake", "--execute", "--log", log,
                 "--listen-from", root / "stream.wav", "--listen-video", root / "stream.mp4") == 0
    captured = capsys.readouterr()
    records, _ = _lines(captured.out)
    assert [(r["heard"]["command"], r["outcome"]) for r in records] == [(COMMANDS[0], "executed")]
    assert "stopped listening (Ctrl-C)" in captured.err and "1 command(s): 1 executed" in captured.err
    calls = _calls(log)
    assert calls[-1] == "disconnect" and "emergency_stop" not in calls  # nothing was moving: no stop needed
    assert len(_motions(log)) == records[0]["plan"]["steps"]


def test_ctrl_c_while_a_plan_is_made_sends_nothing_more(tmp_path, monkeypatch, capsys):
    from agents.arm.plan import Planner

    plan = Planner.plan
    made = []

    def interrupted(self, command):
        if made:
            raise KeyboardInterrupt
        made.append(command)
        return plan(self, command)

    monkeypatch.setattr(Planner, "plan", interrupted)
    log = tmp_path / "calls.jsonl"
    assert navir("run", "--arm", "xarm:fake", "--execute", "--log", log, "--sentence", "go up", "--sentence",
                 "go home") == EXIT_ARM_STOPPED
    captured = capsys.readouterr()
    records, _ = _lines(captured.out)
    assert [r["outcome"] for r in records] == ["executed"]
    assert "interrupted (Ctrl-C) between motions" in captured.err
    calls = _calls(log)
    assert calls[-1] == "disconnect" and "emergency_stop" not in calls
    assert len(_motions(log)) == records[0]["plan"]["steps"]


def test_listen_through_the_microphone_and_the_camera(stream, tmp_path, monkeypatch, capsys):
    """The device path end to end: sounddevice and cv2.VideoCapture replaced by fakes of their APIs."""
    root, _, seconds = stream
    sd = FakeSoundDevice(root / "stream.wav")
    monkeypatch.setitem(sys.modules, "sounddevice", sd)
    log = tmp_path / "calls.jsonl"
    assert navir("run", "--arm", "xarm:fake", "--execute", "--log", log, "--listen", "--model", "audio",
                 "--seconds", f"{seconds:.2f}") == 0
    captured = capsys.readouterr()
    records, _ = _lines(captured.out)
    assert [(r["heard"]["command"], r["outcome"]) for r in records] == [(c, "executed") for c in COMMANDS]
    assert len(_motions(log)) == sum(r["plan"]["steps"] for r in records)
    assert "listening to microphone (default)" in captured.err
    assert sd.streams and all(s.closed for s in sd.streams)  # the device released

    import cv2

    monkeypatch.setattr(cv2, "VideoCapture", FakeVideoCapture.factory(root / "stream.mp4"))
    assert navir("run", "--arm", "xarm:fake", "--listen", "--listen-camera", "3", "--seconds", "1") == 2
    captured = capsys.readouterr()
    assert "no camera at 3" in captured.err and "--listen-camera N" in captured.err and captured.out == ""


class UnpluggedMicrophone(FakeSoundDevice):
    """A microphone pulled out once it has played its recording: its callbacks stop, as PortAudio's do."""

    def InputStream(self, *, callback, **kwargs):
        seconds = len(self.samples) / self.file_rate

        def until_unplugged(indata, frames, time, status):
            if time.inputBufferAdcTime > seconds:
                raise RuntimeError("unplugged")  # sounddevice ends a stream whose callback raises
            callback(indata, frames, time, status)

        return super().InputStream(callback=until_unplugged, **kwargs)


def test_a_lost_microphone_stops_the_run(stream, tmp_path, monkeypatch, capsys):
    root, _, _ = stream
    monkeypatch.setitem(sys.modules, "sounddevice", UnpluggedMicrophone(root / "stream.wav"))
    log = tmp_path / "calls.jsonl"
    assert navir("run", "--arm", "xarm:fake", "--execute", "--log", log, "--listen", "--model", "audio") \
        == EXIT_ARM_STOPPED
    captured = capsys.readouterr()
    records, events = _lines(captured.out)
    assert [(r["heard"]["command"], r["outcome"]) for r in records] == [(c, "executed") for c in COMMANDS]
    assert [e["event"] for e in events] == ["microphone lost"]
    assert "the microphone was lost" in captured.err
    calls = _calls(log)
    assert calls[-1] == "disconnect" and "emergency_stop" not in calls


def test_no_microphone_is_bad_input_and_says_what_to_do(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "sounddevice", None)  # not installed
    assert navir("run", "--arm", "xarm:fake", "--execute", "--listen") == 2
    captured = capsys.readouterr()
    assert "no microphone found" in captured.err and 'pip install "navir[record]"' in captured.err
    assert "navir run --listen-from FILE.wav --listen-video FILE.mp4" in captured.err and captured.out == ""
    monkeypatch.setitem(sys.modules, "sounddevice", FakeSoundDevice(None))  # PortAudio, but no input device
    assert navir("run", "--listen", "--model", "audio") == 2
    err = capsys.readouterr().err
    assert "no microphone found" in err and "--device N" in err


@pytest.mark.parametrize("argv, needle", [
    (["--sentence", "go home", "--push-to-talk"], "--push-to-talk: listening options; they go with --listen"),
    (["--from", "a.wav", "--seconds", "3"], "--seconds: listening options"),
    (["--listen", "--sentence", "go home"], "give no --sentence"),
    (["--listen", "--listen-from", "a.wav"], "not allowed with argument"),
    (["--listen", "--listen-video", "a.mp4"], "--listen-video and --realtime go with --listen-from"),
    (["--listen", "--seconds", "0"], "--seconds must be positive"),
    (["--listen-from", "missing.wav"], "no such file"),
    (["--listen-from", "missing.wav", "--vad", "--push-to-talk"], "not allowed with argument"),
])
def test_listening_options_that_cannot_work_exit_2_before_any_work(no_work, tmp_path, monkeypatch, capsys, argv,
                                                                   needle):
    monkeypatch.chdir(tmp_path)
    assert navir("run", "--arm", "xarm:fake", "--execute", *argv) == 2
    captured = capsys.readouterr()
    assert needle in captured.err and captured.out == ""
