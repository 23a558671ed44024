"""Check a :class:`~agents.arm.plan.MotionPlan` against the cell's limits before anything is sent.

:func:`check_plan` reports every violation with its step index; a plan with any
is refused whole (:func:`require_safe`, :class:`UnsafePlanError`). What is checked:

==============  ==================================================================
workspace       every move's target lies in the calibration's workspace box (the
                box is convex, so a straight move between two targets does too)
orientation     the tool points down (roll 180, pitch 0), as every cell plan does
reach           along every move, sampled every :data:`SAMPLE_MM` mm and
                :data:`SAMPLE_DEG` degrees, the xArm 6's kinematics
                (:func:`navir_env.robot.solve_pose`, the env's own IK, joint ranges
                from ``assets/xarm6/xarm6.xml``) reach the sample within
                :data:`REACH_TOL_MM` without leaving the joint ranges, following
                on from the previous sample's joints (as the controller does)
joint_jump      no joint turns more than :data:`MAX_JOINT_STEP_DEG` between two
                samples (a wrist flip, a singularity)
joint_speed     at the move's speed, no joint turns faster than
                :data:`navir_env.robot.MAX_JOINT_SPEED`; a turn of the wrist on a
                move is read as following the translation (the SDK interpolates
                the orientation along the line), which errs towards refusing;
                a pure turn (under 1 mm of travel) is timed by the controller
tcp_speed,      every move's speed and acceleration are positive and within the
tcp_acc         calibration's ``max_tcp_speed`` / ``max_tcp_acc``
gripper         every gripper position lies between the calibration's open and
                closed positions, at a speed the gripper takes
==============  ==================================================================

The first move starts wherever the arm is; :class:`~agents.arm.xarm.XArmDriver`
checks that spot is in the workspace box before it sends anything.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .calibration import Calibration
from .errors import ArmError
from .plan import Grip, MotionPlan, Move
from .sdk import GRIPPER_SPEED_RANGE, pose_target, tool_down_error

__all__ = [
    "SAMPLE_MM",
    "SAMPLE_DEG",
    "REACH_TOL_MM",
    "MAX_JOINT_STEP_DEG",
    "DOWN_TOL_DEG",
    "UnsafePlanError",
    "Violation",
    "PlanCheck",
    "check_plan",
    "require_safe",
    "move_seconds",
    "static_violations",
]

SAMPLE_MM = 5.0
SAMPLE_DEG = 3.0
REACH_TOL_MM = 1.0
MAX_JOINT_STEP_DEG = 20.0
DOWN_TOL_DEG = 0.5
#: Moves shorter than this (mm) are pure turns of the wrist.
_TURN_ONLY_MM = 1.0


class UnsafePlanError(ArmError, ValueError):
    """A plan that breaks a limit; nothing of it is sent. ``check`` holds every violation."""

    def __init__(self, check: PlanCheck):
        self.check = check
        first = check.violations[0]
        more = len(check.violations) - 1
        super().__init__(f"plan refused: step {first.step}: {first.message}"
                         + (f" (and {more} more violation{'s' if more > 1 else ''})" if more else ""))


@dataclass(frozen=True)
class Violation:
    """One broken limit: the plan step (index into ``plan.steps``), what kind (module docstring), why."""

    step: int
    kind: str
    message: str

    def to_dict(self) -> dict[str, Any]:
        return {"step": self.step, "kind": self.kind, "message": self.message}


@dataclass(frozen=True)
class PlanCheck:
    """The verdict on a plan.

    Attributes:
        violations: every broken limit, in step order.
        joints: the joint angles (deg) the checks found at each move's target, by step index.
        max_joint_speed: the fastest joint turn any move needs (rad/s).
        seconds: the moves' estimated duration (trapezoidal speed profiles; gripper time not counted).
    """

    violations: tuple[Violation, ...]
    joints: dict[int, tuple[float, ...]]
    max_joint_speed: float
    seconds: float

    @property
    def ok(self) -> bool:
        return not self.violations

    def to_dict(self) -> dict[str, Any]:
        from navir_env.api import MAX_JOINT_SPEED

        return {"ok": self.ok, "violations": [v.to_dict() for v in self.violations],
                "max_joint_speed": round(self.max_joint_speed, 4), "joint_speed_limit": MAX_JOINT_SPEED,
                "seconds": round(self.seconds, 2)}


def move_seconds(distance_mm: float, speed: float, acc: float) -> float:
    """Time of a straight move of ``distance_mm`` from rest to rest at ``speed`` (mm/s), ``acc`` (mm/s^2);
    infinite when the speed or the acceleration is not positive."""
    if distance_mm <= 0.0:
        return 0.0
    if speed <= 0.0 or acc <= 0.0:
        return math.inf
    if distance_mm >= speed * speed / acc:
        return distance_mm / speed + speed / acc
    return 2.0 * math.sqrt(distance_mm / acc)


def static_violations(step: Move | Grip, calibration: Calibration) -> list[tuple[str, str]]:
    """``(kind, message)`` for every limit one step breaks by itself (all but the kinematic checks)."""
    out: list[tuple[str, str]] = []
    m = calibration.motion
    if isinstance(step, Move):
        where = calibration.workspace.outside(step.pose[:3])
        if where:
            out.append(("workspace", f"target ({step.pose[0]:.1f}, {step.pose[1]:.1f}, {step.pose[2]:.1f}) mm is "
                                     f"outside the workspace box ({where})"))
        tilt = tool_down_error(step.pose)
        if tilt > DOWN_TOL_DEG:
            out.append(("orientation", f"the tool is tilted {tilt:.1f} deg from pointing down"))
        if not 0.0 < step.speed <= m.max_tcp_speed:
            out.append(("tcp_speed", f"speed {step.speed:g} mm/s is outside 0 .. max_tcp_speed {m.max_tcp_speed:g}"))
        if not 0.0 < step.acc <= m.max_tcp_acc:
            out.append(("tcp_acc", f"acceleration {step.acc:g} mm/s^2 is outside 0 .. max_tcp_acc "
                                   f"{m.max_tcp_acc:g}"))
    else:
        lo, hi = calibration.gripper.pulse_range
        if not lo <= step.pulse <= hi:
            out.append(("gripper", f"gripper position {step.pulse:g} is outside the calibrated {lo:g} .. {hi:g}"))
        if not GRIPPER_SPEED_RANGE[0] <= step.speed <= GRIPPER_SPEED_RANGE[1]:
            out.append(("gripper", f"gripper speed {step.speed:g} r/min is outside {GRIPPER_SPEED_RANGE[0]:g} .. "
                                   f"{GRIPPER_SPEED_RANGE[1]:g}"))
    return out


def _samples(a: Sequence[float] | None, b: Sequence[float]) -> list[tuple[np.ndarray, float, float]]:
    """(position mm, yaw rad, travel mm from the previous sample) along the straight move a -> b."""
    pb, yb = pose_target(b)
    if a is None:
        return [(pb, yb, 0.0)]
    pa, ya = pose_target(a)
    turn = (yb - ya + math.pi) % (2 * math.pi) - math.pi
    dist = float(np.linalg.norm(pb - pa))
    n = max(1, math.ceil(dist / SAMPLE_MM), math.ceil(abs(math.degrees(turn)) / SAMPLE_DEG))
    return [(pa + (pb - pa) * (k / n), ya + turn * (k / n), dist / n) for k in range(1, n + 1)]


def check_plan(plan: MotionPlan, calibration: Calibration) -> PlanCheck:
    """Every violation of ``plan`` against ``calibration`` and the xArm 6's kinematics (module docstring)."""
    from navir_env.api import MAX_JOINT_SPEED, Arm, robot_model, solve_pose

    arm = Arm(robot_model())
    violations: list[Violation] = []
    joints: dict[int, tuple[float, ...]] = {}
    q = np.asarray(plan.start_joints, float)
    prev: Sequence[float] | None = None
    fastest = 0.0
    seconds = 0.0
    max_step = math.radians(MAX_JOINT_STEP_DEG)
    for i, step in enumerate(plan.steps):
        violations += [Violation(i, kind, msg) for kind, msg in static_violations(step, calibration)]
        if not isinstance(step, Move):
            continue
        found = _follow(i, step, prev, q, arm, solve_pose, max_step, MAX_JOINT_SPEED)
        violations += found.violations
        if found.q is not None:
            q = found.q
            joints[i] = tuple(round(math.degrees(v), 3) for v in q)
        fastest = max(fastest, found.joint_speed)
        if prev is not None and step.speed > 0.0 and step.acc > 0.0:  # else already a violation
            seconds += move_seconds(float(np.linalg.norm(np.subtract(step.pose[:3], prev[:3]))), step.speed, step.acc)
        prev = step.pose
    return PlanCheck(tuple(violations), joints, fastest, seconds)


@dataclass
class _Followed:
    q: np.ndarray | None
    joint_speed: float
    violations: list[Violation]


def _follow(i: int, step: Move, prev, q: np.ndarray, arm, solve_pose, max_step: float,
            max_speed: float) -> _Followed:
    """Track ``step``'s straight move from ``prev`` with IK, sample by sample, from joints ``q``."""
    samples = _samples(prev, step.pose)
    turn_only = sum(s[2] for s in samples) < _TURN_ONLY_MM
    speed = 0.0
    out: list[Violation] = []
    for pos_mm, yaw, travel in samples:
        q_new, err = solve_pose(pos_mm / 1000.0, yaw, q0=q)
        outside = (q_new < arm.lower - 1e-6) | (q_new > arm.upper + 1e-6)
        if err * 1000.0 > REACH_TOL_MM or outside.any():
            out.append(Violation(i, "reach", f"no joint angles within the xArm 6's joint ranges reach "
                                             f"({pos_mm[0]:.1f}, {pos_mm[1]:.1f}, {pos_mm[2]:.1f}) mm, yaw "
                                             f"{math.degrees(yaw):.1f} deg (IK error {err * 1000.0:.1f} mm)"))
            return _Followed(None, speed, out)
        dq = np.abs(q_new - q)
        if prev is not None and dq.max() > max_step:
            j = int(dq.argmax())
            out.append(Violation(i, "joint_jump", f"joint{j + 1} turns {math.degrees(dq[j]):.0f} deg between two "
                                                  f"samples {SAMPLE_MM:g} mm apart (a flip or a singularity)"))
            return _Followed(None, speed, out)
        if prev is not None and not turn_only and travel > 0.0:
            speed = max(speed, float(dq.max()) * step.speed / travel)
        q = q_new
    if speed > max_speed:
        out.append(Violation(i, "joint_speed", f"at {step.speed:g} mm/s a joint must turn at {speed:.2f} rad/s, "
                                               f"over the xArm 6's {max_speed:g} rad/s"))
    return _Followed(q, speed, out)


def require_safe(plan: MotionPlan, calibration: Calibration) -> PlanCheck:
    """:func:`check_plan`, raising :class:`UnsafePlanError` when anything is violated."""
    check = check_plan(plan, calibration)
    if not check.ok:
        raise UnsafePlanError(check)
    return check
