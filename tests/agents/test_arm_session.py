"""The run loop: what is carried out, what is refused and why, and the cell's account between commands."""

from __future__ import annotations

import numpy as np
import pytest

from agents.arm.calibration import cell_calibration
from agents.arm.heard import Heard, from_sentences
from agents.arm.plan import Planner
from agents.arm.session import CellState, Outcome, run_session
from agents.arm.xarm import ArmFault
from navir_avsr.lang.grammar import Command, parse


class RecordingArm:
    """An arm that records the plans it is given (and can fail at the n-th)."""

    def __init__(self, fail_at: int | None = None):
        self.plans = []
        self.fail_at = fail_at

    def execute(self, plan):
        self.plans.append(plan)
        if self.fail_at is not None and len(self.plans) == self.fail_at:
            raise ArmFault("step 3: set_position returned code 1; emergency_stop() sent", stopped=True, step=3)
        return {"steps_sent": len(plan.steps)}


@pytest.fixture(scope="module")
def planner():
    with Planner(cell_calibration()) as p:
        yield p


def _run(planner, heard, arm, **kw):
    records = []
    summary = run_session(heard, planner, arm, emit=records.append, **kw)
    return summary, records


def test_heard_sentences_in_and_out_of_the_grammar():
    heard = list(from_sentences(["Pick up the  BATTERY", "grab the banana", ""]))
    assert heard[0] == Heard("sentence", "pick up the battery", Command("pick", "battery"), True)
    assert heard[1].command is None and "banana" in heard[1].note and not heard[1].reliable
    assert heard[2].command is None


class _Recognition:
    def __init__(self, sentence, fallback=None, greedy=None):
        self.sentence, self.fallback = sentence, fallback
        self.greedy = sentence if greedy is None else greedy
        self.command = parse(sentence)

    @property
    def reliable(self):
        return self.fallback is None and self.greedy == self.sentence


def test_heard_from_a_recognition_keeps_its_doubt():
    sure = Heard.from_recognition(_Recognition("go home"), "live")
    assert sure.reliable and sure.command == Command("goto", location="home") and sure.note == ""
    guessed = Heard.from_recognition(_Recognition("go home", fallback="extend"), "live")
    assert not guessed.reliable and "forced" in guessed.note and guessed.command is not None
    misread = Heard.from_recognition(_Recognition("go home", greedy="go"), "live")
    assert not misread.reliable and "'go'" in misread.note


def test_everything_heard_is_carried_out_in_order(planner):
    arm = RecordingArm()
    sentences = ["pick up the battery", "put the battery in the box", "move the green cube into the bin", "go up",
                 "rotate the mouse clockwise"]
    summary, records = _run(planner, from_sentences(sentences), arm)
    assert [p.command for p in arm.plans] == [parse(s) for s in sentences]
    assert [r["outcome"] for r in records] == [Outcome.EXECUTED] * 5 and summary.all_done
    r = records[0]
    assert {"heard", "plan", "checks", "executed"} <= set(r) and r["checks"]["ok"]
    assert r["executed"] == {"steps_sent": len(arm.plans[0].steps)}


def test_bad_input_is_reported_and_the_loop_goes_on(planner):
    arm = RecordingArm()
    heard = [Heard("mic", "", None, False, "cannot decode: audio is silent"),
             Heard("mic", "reach the mouse", Command("goto", "mouse"), False, "the unconstrained reading was 'the'"),
             *from_sentences(["grab the banana", "go home"])]
    asked = []
    summary, records = _run(planner, heard, arm, confirm=lambda h: asked.append(h.sentence) or False)
    assert [r["outcome"] for r in records] == [Outcome.NOT_UNDERSTOOD, Outcome.UNRELIABLE, Outcome.NOT_UNDERSTOOD,
                                               Outcome.EXECUTED]
    assert asked == ["reach the mouse"]  # only the unreliable decode is put to the operator
    assert [p.command for p in arm.plans] == [Command("goto", location="home")]  # nothing else moved
    assert not summary.all_done and "silent" in records[0]["reason"] and "plan" not in records[1]
    # confirmed, the unreliable decode is carried out
    _, records = _run(planner, heard[1:2], arm, confirm=lambda h: True)
    assert records[0]["outcome"] == Outcome.EXECUTED and arm.plans[-1].command == Command("goto", "mouse")


def test_the_cell_account_refuses_what_the_calibration_no_longer_describes(planner):
    arm = RecordingArm()
    sentences = ["put the mouse in the box",        # 0 refused: nothing in the gripper
                 "pick up the mouse",               # 1
                 "go home",                         # 2 refused: the gripper holds the mouse
                 "put the mouse in the bin",        # 3
                 "pick up the mouse",               # 4 refused: the mouse was put in the bin
                 "rotate the battery clockwise",    # 5
                 "go above the battery",            # 6 refused: the battery was turned
                 "go home"]                         # 7
    _, records = _run(planner, from_sentences(sentences), arm)
    outcomes = [r["outcome"] for r in records]
    assert outcomes == [Outcome.REFUSED, Outcome.EXECUTED, Outcome.REFUSED, Outcome.EXECUTED, Outcome.REFUSED,
                        Outcome.EXECUTED, Outcome.REFUSED, Outcome.EXECUTED]
    assert "pick it up first" in records[0]["reason"] and "holds the mouse" in records[2]["reason"]
    assert "put in the bin by command 3" in records[4]["reason"] and "turned by command 5" in records[6]["reason"]
    assert len(arm.plans) == 4
    # a dry run keeps the same account, as if each plan had run
    _, dry = _run(planner, from_sentences(sentences), None)
    assert [r["outcome"] for r in dry] == [o if o != Outcome.EXECUTED else Outcome.PLANNED for o in outcomes]
    state = CellState()
    assert state.refusal(Command("goto", location="up")) == ""


def test_unsafe_plans_are_refused_with_the_step(planner):
    d = planner.calibration.to_dict()
    d["workspace"]["upper"][1] = 140.0  # the green cube and the battery (y = 150 mm) are outside the box
    from agents.arm.calibration import Calibration

    arm = RecordingArm()
    with Planner(Calibration.from_dict(d)) as tight:
        _, records = _run(tight, from_sentences(["grab the green cube", "go to ready"]), arm)
    assert records[0]["outcome"] == Outcome.REFUSED and "outside the workspace box" in records[0]["reason"]
    v = records[0]["checks"]["violations"]
    assert v and v[0]["kind"] == "workspace" and isinstance(v[0]["step"], int)
    assert records[1]["outcome"] == Outcome.EXECUTED and [p.command.location for p in arm.plans] == ["ready"]


def test_a_stopped_arm_ends_the_run_after_its_record(planner):
    arm = RecordingArm(fail_at=2)
    records = []
    with pytest.raises(ArmFault, match="emergency_stop"):
        run_session(from_sentences(["go up", "go home", "go to ready"]), planner, arm, emit=records.append)
    assert [r["outcome"] for r in records] == [Outcome.EXECUTED, Outcome.ARM_STOPPED]
    assert records[1]["executed"] == {"stopped": True, "step": 3} and len(arm.plans) == 2


def test_an_unreadable_clip_is_reported_and_the_next_one_decoded(tmp_path):
    from agents.arm.heard import from_files

    class VideoOnly:
        needs_audio, needs_video = False, True

        def recognize(self, audio, sample_rate, frames):
            assert audio is None and frames.ndim == 3
            return _Recognition("go home")

    broken = tmp_path / "unplugged.mp4"
    broken.write_bytes(b"\x00\x00\x00\x18ftypisom" + b"\x00" * 64)  # the camera went away mid-file
    from navir_avsr.media.io import write_video

    write_video(tmp_path / "lips.mp4", np.zeros((10, 44, 88), np.uint8), 25)
    heard = list(from_files([(None, broken), (None, tmp_path / "lips.mp4")], VideoOnly()))
    assert heard[0].command is None and heard[0].note.startswith("cannot decode") and not heard[0].reliable
    assert heard[1].command == Command("goto", location="home") and heard[1].reliable


def test_the_simulated_arm_reports_a_plan_that_fails_there(planner):
    from agents.arm.calibration import Calibration
    from agents.arm.simarm import SimArm

    d = planner.calibration.to_dict()
    d["objects"]["battery"] = [520.0, 220.0, 0.0]  # not where the plan was made for
    elsewhere = Calibration.from_dict(d)
    plan = planner.plan(Command("pick", "battery"))

    with SimArm(elsewhere) as sim:  # plays the plan in a cell laid out otherwise than the one it was made for
        played = sim.execute(plan)
        assert not played["success"] and "battery" in played["reason"]
        _, records = _run(planner, from_sentences(["pick up the battery"]), sim)
    assert records[0]["outcome"] == Outcome.FAILED and "did not succeed in the simulated cell" in records[0]["reason"]
    with SimArm(planner.calibration) as sim:
        assert sim.execute(plan)["success"]


def test_a_live_front_end_plugs_in(planner):
    from agents.arm.heard import from_live

    class LiveHeard:  # what navir_avsr.live.listen yields for a command (its Heard)
        def __init__(self, sentence, confirm, why=()):
            self.sentence, self.command, self.confirm, self.why = sentence, parse(sentence), confirm, why

    class Notice:
        event = "camera lost"

    notices = []
    items = [LiveHeard("go up", False), Notice(), LiveHeard("go home", True, ("lips not seen",))]
    heard = list(from_live(items, on_notice=notices.append))
    assert [h.reliable for h in heard] == [True, False] and heard[1].note == "lips not seen"
    assert len(notices) == 1 and notices[0].event == "camera lost"
    arm = RecordingArm()
    _, records = _run(planner, heard, arm)
    assert [r["outcome"] for r in records] == [Outcome.EXECUTED, Outcome.UNRELIABLE]  # a guess is never executed
    assert [p.command.location for p in arm.plans] == ["up"]
    live = pytest.importorskip("navir_avsr.live", reason="the live front end is not in this checkout")
    real = live.Heard("go up", parse("go up"), 0.0, True, False, (), 1.0, 0.0, 1.0, None, None)
    assert list(from_live([real, live.Notice("no speech", 2.0)]))[0].reliable
