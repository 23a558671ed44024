"""Plans from the scripted expert in the calibrated cell, and the checks that refuse unsafe ones."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from agents.arm.calibration import Calibration, cell_calibration
from agents.arm.plan import Grip, Move, PlanError, Planner, simplify
from agents.arm.safety import UnsafePlanError, check_plan, move_seconds, require_safe
from navir_avsr.lang.grammar import Command
from navir_env.robot import MAX_JOINT_SPEED
from navir_env.scene import OBJECT_SPECS, TABLE_TOP
from tests.agents_helpers import ONE_PER_VERB


@pytest.fixture(scope="module")
def cal() -> Calibration:
    return cell_calibration()


@pytest.fixture(scope="module")
def plans(cal):
    with Planner(cal) as planner:
        yield {c: planner.plan(c) for c in (*ONE_PER_VERB, Command("pick", "green_cube"), Command("goto", "mouse"))}


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = 0.0 if not ab.any() else float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def test_simplify_keeps_corners_and_bounds_the_error():
    line = np.column_stack([np.linspace(0, 10, 11), np.zeros(11)])
    assert simplify(line, 0.5) == [0, 10]
    corner = np.vstack([line, np.column_stack([np.full(10, 10.0), np.linspace(1, 10, 10)])])
    assert simplify(corner, 0.5) == [0, 10, 20]
    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.normal(size=(200, 3)), axis=0)
    kept = simplify(walk, 1.0)
    assert kept[0] == 0 and kept[-1] == 199 and len(kept) < 200
    for a, b in zip(kept, kept[1:]):
        for i in range(a + 1, b):
            assert _segment_distance(walk[i], walk[a], walk[b]) <= 1.0 + 1e-9


def test_every_verb_plans_a_successful_episode(plans, cal):
    for command, plan in plans.items():
        assert plan.sim["success"], (command, plan.sim)
        assert plan.command == command
        assert isinstance(plan.steps[0], Grip) and isinstance(plan.steps[1], Move)  # set the gripper, go to the start
        assert plan.steps[1].pose == pytest.approx(plan.path[0])
        for s in plan.moves:
            assert s.speed == cal.motion.tcp_speed and s.acc == cal.motion.tcp_acc
            assert s.pose[3:5] == (180.0, 0.0)
        json.dumps(plan.to_dict())
        assert len(plan.lines()) == len(plan.steps) + 1


def test_pick_grasps_at_the_calibrated_spot_and_lifts(plans, cal):
    plan = plans[Command("pick", "green_cube")]
    x, y, _ = cal.objects["green_cube"]
    close = next(i for i, s in enumerate(plan.steps) if isinstance(s, Grip) and s.pulse == cal.gripper.closed)
    grasp = plan.steps[close - 1]
    assert isinstance(grasp, Move) and grasp.phase == "descend"
    half = OBJECT_SPECS["green_cube"].half_height
    assert grasp.pose[:3] == pytest.approx((x, y, (TABLE_TOP + half) * 1000.0), abs=2.0)
    assert plan.moves[-1].pose[2] > grasp.pose[2] + 100.0  # lifted at least 10 cm
    assert [s.pulse for s in plan.steps if isinstance(s, Grip)] == [cal.gripper.open, cal.gripper.closed]


def test_moves_follow_the_recorded_targets_within_tolerance(plans):
    for command, plan in plans.items():
        pts = np.array([m.pose[:3] for m in plan.moves])
        for p in np.array(plan.path)[:, :3]:
            d = min(_segment_distance(p, a, b) for a, b in zip(pts, pts[1:])) if len(pts) > 1 else \
                float(np.linalg.norm(p - pts[0]))
            assert d <= 2.0 + 1e-6, (command, p, d)


def test_plans_follow_the_calibration(cal):
    # The whole cell 60 mm further out: the grasp goes there too.
    d = cal.to_dict()
    d["objects"] = {n: [x + 60.0, y, yaw] for n, (x, y, yaw) in d["objects"].items()}
    shifted = Calibration.from_dict(d)
    with Planner(shifted) as planner:
        plan = planner.plan(Command("pick", "yellow_cube"))
    close = next(i for i, s in enumerate(plan.steps) if isinstance(s, Grip) and s.pulse == cal.gripper.closed)
    assert plan.steps[close - 1].pose[:2] == pytest.approx((360.0, 0.0), abs=2.0)


def test_a_plan_that_fails_in_the_cell_is_refused(cal):
    d = cal.to_dict()
    # on the table and within the arm's reach (the loader takes it), behind the base: out of the controller's box
    d["objects"]["battery"] = [-150.0, 0.0, 90.0]
    with Planner(Calibration.from_dict(d)) as planner:
        with pytest.raises(PlanError, match="did not succeed in the simulated cell") as info:
            planner.plan(Command("pick", "battery"))
    assert isinstance(info.value, RuntimeError)


def test_checked_plans_pass_with_joint_speeds_in_range(plans, cal):
    for command, plan in plans.items():
        check = require_safe(plan, cal)
        assert check.ok and 0.0 < check.max_joint_speed < MAX_JOINT_SPEED
        assert set(check.joints) == {i for i, s in enumerate(plan.steps) if isinstance(s, Move)}


def _with_step(plan, i, **changes):
    steps = list(plan.steps)
    steps[i] = dataclasses.replace(steps[i], **changes)
    return dataclasses.replace(plan, steps=tuple(steps))


def test_a_target_outside_the_workspace_is_refused_with_its_step(plans, cal):
    plan = plans[Command("pick", "green_cube")]
    d = cal.to_dict()
    d["workspace"]["upper"][1] = 140.0  # the green cube (y = 150 mm) is now beyond the box
    tight = Calibration.from_dict(d)
    check = check_plan(plan, tight)
    assert not check.ok
    first = next(i for i, s in enumerate(plan.steps) if isinstance(s, Move) and s.pose[1] > 140.0 + 1e-6)
    assert check.violations[0].step == first and check.violations[0].kind == "workspace"
    assert "y 1" in check.violations[0].message and "> 140.0" in check.violations[0].message
    with pytest.raises(UnsafePlanError, match=f"step {first}: target .* outside the workspace box") as info:
        require_safe(plan, tight)
    assert isinstance(info.value, ValueError) and info.value.check.violations == check.violations


def test_speed_orientation_gripper_and_reach_are_checked(plans, cal):
    plan = plans[Command("rotate", "mouse")]
    i = next(i for i, s in enumerate(plan.steps) if isinstance(s, Move) and i > 1)
    j = next(j for j, s in enumerate(plan.steps) if isinstance(s, Grip))
    pose = plan.steps[i].pose
    cases = [
        (_with_step(plan, i, speed=cal.motion.max_tcp_speed + 1.0), "tcp_speed"),
        (_with_step(plan, i, acc=0.0), "tcp_acc"),
        (_with_step(plan, i, pose=(*pose[:3], 170.0, 10.0, pose[5])), "orientation"),
        (_with_step(plan, j, pulse=cal.gripper.open + 5.0), "gripper"),
        (_with_step(plan, i, pose=(690.0, 540.0, 30.0, 180.0, 0.0, 0.0)), "reach"),  # in the box, out of reach
    ]
    for bad, kind in cases:
        check = check_plan(bad, cal)
        assert [(v.step, v.kind) for v in check.violations][:1] == [(i if kind != "gripper" else j, kind)], \
            (kind, check.violations)


def test_a_fast_wrist_turn_on_a_short_move_breaks_the_joint_speed(plans, cal):
    plan = plans[Command("goto", location="up")]
    last = len(plan.steps) - 1
    x, y, z, roll, pitch, yaw = plan.steps[last].pose
    prev = plan.steps[last - 1].pose
    # 5 mm of travel while the wrist turns 90 degrees at 250 mm/s: ~80 rad/s on joint 6
    fast = _with_step(plan, last, pose=(prev[0] + 5.0, prev[1], prev[2], roll, pitch, prev[5] + 90.0),
                      speed=cal.motion.max_tcp_speed)
    check = check_plan(fast, cal)
    assert [v.kind for v in check.violations] == ["joint_speed"] and check.violations[0].step == last
    assert check.max_joint_speed > MAX_JOINT_SPEED


def test_move_seconds_is_a_trapezoid():
    assert move_seconds(0.0, 100.0, 1000.0) == 0.0
    assert move_seconds(100.0, 100.0, 1000.0) == pytest.approx(1.1)  # cruise 0.9 s + ramps
    assert move_seconds(1.0, 100.0, 1000.0) == pytest.approx(2 * math.sqrt(1.0 / 1000.0))
    assert move_seconds(1.0, 0.0, 1000.0) == math.inf
