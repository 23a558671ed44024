"""``MotionPlan``: the scripted expert's plan for one decoded command, as Cartesian moves and gripper commands.

:class:`Planner` runs :class:`~agents.scripted.ScriptedExpert` in ``NavirCell-v0``
laid out from a :class:`~agents.arm.calibration.Calibration` (the reset option
``layout``), on the *decoded* command: the env is given it as its episode's
command, so the :class:`~agents.oracle.OracleCommand` wrapper hands the expert
exactly what was heard; there is no other truth in a live cell. Every control step
it records, from the public observation, the controller's targets the arm follows
(``TARGET_POS``, ``TARGET_YAW``, ``GRIPPER_TARGET``: :mod:`navir_env.obs`) and the
expert's phase, until the episode has succeeded and the targets have held still
for :data:`HOLD_STEPS` steps (the plan's final hold). A plan that does not succeed
in the simulated cell, or blows the physics up, is refused (:class:`PlanError`):
what would not work in the model is never sent to the arm.

The recorded targets become steps:

1. ``grip`` to the opening the episode starts with, then ``move`` to its start pose;
2. between gripper changes, the target path simplified (Ramer-Douglas-Peucker) to
   the fewest straight moves that stay within ``pos_tol_mm`` and ``yaw_tol_deg`` of
   it, each sent at the calibration's ``tcp_speed`` and ``tcp_acc``;
3. a ``grip`` wherever the gripper target changes, the arm standing still.

Poses are the arm's (base frame, SDK units: :mod:`agents.arm.sdk`); gripper
positions are pulses (:meth:`~agents.arm.calibration.Calibration.pulse`). A plan
prints readably (:meth:`MotionPlan.lines`, the dry run's output) and serialises to
JSON (:meth:`MotionPlan.to_dict`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from navir_avsr.lang.grammar import Command
from navir_avsr.media.spec import LIP_SHAPE
from navir_env.api import GRIPPER, GRIPPER_TARGET, JOINT_POS, TARGET_POS, TARGET_YAW

from .calibration import Calibration
from .errors import ArmError
from .sdk import Pose

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = ["HOLD_STEPS", "PlanError", "Move", "Grip", "Step", "MotionPlan", "Planner", "simplify", "cell_env"]

#: Control steps of stillness (targets and fingers) after success that mark the plan's end.
HOLD_STEPS = 5


class PlanError(ArmError, RuntimeError):
    """No plan for the command: it did not succeed in the simulated cell (the message says why)."""


@dataclass(frozen=True)
class Move:
    """A straight TCP move to ``pose`` (base frame, mm / deg) at ``speed`` (mm/s) and ``acc`` (mm/s^2)."""

    pose: Pose
    speed: float
    acc: float
    phase: str
    kind: ClassVar[str] = "move"

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "pose": [round(v, 3) for v in self.pose], "speed": self.speed, "acc": self.acc,
                "phase": self.phase}


@dataclass(frozen=True)
class Grip:
    """Set the gripper to ``pulse`` (SDK position) at ``speed`` (r/min), the arm standing still."""

    pulse: float
    speed: float
    phase: str
    kind: ClassVar[str] = "grip"

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "pulse": round(self.pulse, 3), "speed": self.speed, "phase": self.phase}


Step = Move | Grip


@dataclass(frozen=True)
class MotionPlan:
    """What the arm is to do for one command.

    Attributes:
        command: the decoded command planned for.
        steps: the moves and gripper commands, in order.
        start_joints: the simulated arm's joint angles (rad) as the plan starts: the IK branch
            the checks follow.
        path: the controller's target (an SDK pose) at every control step of the simulated
            episode, the plan before simplification.
        sim: the simulated episode: ``success``, ``reason``, ``steps``, ``seconds``, ``seed``.
        calibration: the calibration's name.
    """

    command: Command
    steps: tuple[Step, ...]
    start_joints: tuple[float, ...]
    path: tuple[Pose, ...] = field(repr=False)
    sim: Mapping[str, Any]
    calibration: str

    @property
    def moves(self) -> list[Move]:
        return [s for s in self.steps if isinstance(s, Move)]

    def path_length_mm(self) -> float:
        """Length of the TCP's straight moves, from the start pose on (mm)."""
        pts = np.array([m.pose[:3] for m in self.moves])
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) if len(pts) > 1 else 0.0

    def summary(self) -> dict[str, Any]:
        return {"command": self.command.to_dict(), "steps": len(self.steps), "moves": len(self.moves),
                "grips": len(self.steps) - len(self.moves), "path_mm": round(self.path_length_mm(), 1),
                "sim": dict(self.sim), "calibration": self.calibration}

    def to_dict(self) -> dict[str, Any]:
        return {**self.summary(), "start_joints": [round(v, 6) for v in self.start_joints],
                "plan": [s.to_dict() for s in self.steps], "path": [[round(v, 2) for v in p] for p in self.path]}

    def lines(self) -> list[str]:
        """The plan as text: a header, then one line per step."""
        s = self.sim
        out = [f"plan for {self.command} in '{self.calibration}': {len(self.steps)} steps "
               f"({len(self.moves)} moves, {self.path_length_mm():.0f} mm), simulated: "
               f"{'success' if s.get('success') else 'FAILED'} in {s.get('steps')} control steps "
               f"({s.get('seconds', 0.0):.2f} s)"]
        for i, step in enumerate(self.steps):
            if isinstance(step, Move):
                x, y, z, roll, pitch, yaw = (round(v, 1) + 0.0 for v in step.pose)  # + 0.0: no "-0.0"
                out.append(f"  {i:3d}  move  x {x:7.1f}  y {y:7.1f}  z {z:7.1f} mm  roll {roll:6.1f}  pitch "
                           f"{pitch:5.1f}  yaw {yaw:7.1f} deg  at {step.speed:g} mm/s  [{step.phase}]")
            else:
                out.append(f"  {i:3d}  grip  {step.pulse:6.1f} pulses at {step.speed:g} r/min  [{step.phase}]")
        return out


def simplify(points: np.ndarray, tol: float = 1.0) -> list[int]:
    """Indices of the points Ramer-Douglas-Peucker keeps: every dropped point lies within ``tol`` of the
    polyline through the kept ones (the first and last are always kept).

    Args:
        points: (N, D), already scaled so that ``tol`` is the same distance along every axis.
    """
    p = np.asarray(points, float)
    n = len(p)
    if n <= 2:
        return list(range(n))
    keep = np.zeros(n, bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = p[b] - p[a]
        rel = p[a + 1:b] - p[a]
        length2 = float(seg @ seg)
        if length2 > 0.0:
            t = np.clip(rel @ seg / length2, 0.0, 1.0)
            dist = np.linalg.norm(rel - t[:, None] * seg, axis=1)
        else:
            dist = np.linalg.norm(rel, axis=1)
        i = int(np.argmax(dist))
        if dist[i] > tol:
            k = a + 1 + i
            keep[k] = True
            stack += [(a, k), (k, b)]
    return np.flatnonzero(keep).tolist()


def _silent_clip(sentence: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    # The command is already decoded: no one speaks in these episodes.
    return np.zeros(0, np.float32), np.zeros((0, *LIP_SHAPE), np.uint8)


def cell_env(**env_kwargs: Any) -> gym.Env:
    """The simulated cell plans are made and played in: ``NavirCell-v0`` with no speech and no end at success,
    under :class:`~agents.oracle.OracleCommand` (the episode's command is the decoded one it is reset with).

    ``env_kwargs`` go to ``gym.make`` (``render_mode``, ``max_episode_steps``, ...).
    """
    import gymnasium as gym

    import navir_env  # noqa: F401  (registers NavirCell-v0)
    from agents.oracle import OracleCommand

    return OracleCommand(gym.make("NavirCell-v0", clip_source=_silent_clip, terminate_on_success=False,
                                  **env_kwargs))


class Planner:
    """Makes :class:`MotionPlan` s in the simulated cell laid out from a calibration (see the module docstring).

    Args:
        calibration: the cell.
        seed: the planning episodes' seed (it fixes the simulated start pose).
        pos_tol_mm, yaw_tol_deg: how far the straight moves may stray from the recorded target path.

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, calibration: Calibration, *, seed: int = 0, pos_tol_mm: float = 2.0,
                 yaw_tol_deg: float = 1.0):
        self.calibration = calibration
        self.seed = int(seed)
        self.pos_tol_mm = float(pos_tol_mm)
        self.yaw_tol_deg = float(yaw_tol_deg)
        self.env = cell_env()

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> Planner:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def plan(self, command: Command) -> MotionPlan:
        """The plan for ``command``.

        Raises:
            PlanError: the command names nothing the cell can act on, or its plan did not succeed
                in the simulated cell (the reason is the episode's).
        """
        from agents.scripted import ScriptedExpert

        try:
            obs, info = self.env.reset(seed=self.seed, options={"command": command,
                                                               "layout": self.calibration.layout()})
        except ValueError as exc:  # a command no task takes (GrammarError is one)
            raise PlanError(f"cannot plan {command}: {exc}") from None
        expert = ScriptedExpert()
        expert.reset()
        start_joints = tuple(float(v) for v in obs["robot"][JOINT_POS])
        samples = [_sample(obs, "start")]
        still, steps, success, reason = 0, 0, False, ""
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = self.env.step(expert.act(obs))
            steps += 1
            samples.append(_sample(obs, expert.phase))
            success, reason = bool(info["is_success"]), str(info.get("reason", ""))
            if info.get("physics_fault"):
                raise PlanError(f"the plan for {command} failed in the simulated cell: {reason}")
            still = still + 1 if _still(samples[-2], samples[-1]) else 0
            if success and still >= HOLD_STEPS:
                break
        else:
            raise PlanError(f"the plan for {command} did not succeed in the simulated cell in {steps} control "
                            f"steps: {reason or 'no reason given'}")
        dt = float(self.env.unwrapped.dt)
        sim = {"success": success, "reason": reason, "steps": steps, "seconds": round(steps * dt, 3),
               "seed": self.seed}
        return self._plan(command, samples, start_joints, sim)

    def _plan(self, command: Command, samples: Sequence[tuple], start_joints: tuple[float, ...],
              sim: dict) -> MotionPlan:
        cal = self.calibration
        speed, acc = cal.motion.tcp_speed, cal.motion.tcp_acc
        pos = np.array([s[0] for s in samples])
        yaw = np.array([s[1] for s in samples])
        grip = np.array([s[2] for s in samples])
        # mm on the position axes, and the yaw scaled so that yaw_tol_deg is as far as pos_tol_mm
        scaled = np.column_stack([pos * 1000.0 / self.pos_tol_mm, np.degrees(yaw) / self.yaw_tol_deg])

        steps: list[Step] = [Grip(cal.pulse(grip[0]), cal.gripper.speed, "start"),
                             Move(cal.to_base(pos[0], yaw[0]), speed, acc, "start")]
        last = 0

        def moves_to(end: int) -> None:
            for i in simplify(scaled[last:end + 1])[1:]:
                k = last + i
                m = Move(cal.to_base(pos[k], yaw[k]), speed, acc, samples[k][4])
                prev = next((s for s in reversed(steps) if isinstance(s, Move)), None)
                if prev is None or not _same_pose(prev.pose, m.pose):
                    steps.append(m)

        for k in range(1, len(samples)):
            if grip[k] != grip[k - 1]:
                moves_to(k - 1)
                steps.append(Grip(cal.pulse(grip[k]), cal.gripper.speed, samples[k][4]))
                last = k - 1
        moves_to(len(samples) - 1)
        path = tuple(cal.to_base(p, y) for p, y in zip(pos, yaw))
        return MotionPlan(command, tuple(steps), start_joints, path, sim, cal.name)


def _sample(obs: Mapping[str, Any], phase: str) -> tuple:
    """What one control step records: the controller's targets, the measured opening, the expert's phase."""
    r = np.asarray(obs["robot"], float)
    return (r[TARGET_POS].copy(), float(r[TARGET_YAW]), float(r[GRIPPER_TARGET]), float(r[GRIPPER]), phase)


def _still(a: tuple, b: tuple) -> bool:
    return bool(np.max(np.abs(a[0] - b[0])) < 1e-4 and abs(a[1] - b[1]) < 1e-3 and a[2] == b[2]
                and abs(a[3] - b[3]) < 5e-4)


def _same_pose(a: Pose, b: Pose) -> bool:
    return bool(np.max(np.abs(np.subtract(a[:3], b[:3]))) < 0.1
                and abs((a[5] - b[5] + 180.0) % 360.0 - 180.0) < 0.05)
