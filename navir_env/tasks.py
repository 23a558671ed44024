"""One task per verb: initial state, physical success check, reward.

A task is built from the *spoken* (ground-truth) :class:`Command`. It uses the
command only to set up the episode and to judge and reward the physical
outcome; it never produces observations, so nothing a policy sees can leak the
command.

Success predicates (all read the simulator state only):

========  ==================================================================
move      the named object rests inside the named container: centre inside
          the inner walls, below the rim and above the floor, slower than
          :data:`REST_SPEED`, and not touching the robot.
place     as ``move``; the episode starts with the object in the gripper.
pick      the named object is held (touching both finger pads) with its
          bottom at least :data:`LIFT_HEIGHT` above the table.
goto      the TCP is within :data:`GOTO_TOLERANCE` of the target:
          :data:`GOTO_CLEARANCE` above the named object's centre, or above
          the named container's rim, or the named pose's TCP position.
rotate    the named object has turned clockwise (seen from above, i.e. a
          negative turn about +z) by at least :data:`ROTATE_ANGLE` since the
          start, and is still on the table: resting height within 1.5 cm,
          upright within 20 degrees (not checked for the ball), not inside a
          container, and released (not touching the robot). The turn is
          accumulated step by step, so turns past 180 degrees count.
========  ==================================================================

Rewards: sparse by default, 1 on success and 0 otherwise. Dense shaping
(``dense=True``) adds a non-positive term to the sparse reward (distances in m):

========  ==================================================================
move      - |tcp - object| - 2 |object_xy - container_xy|
place     - 2 |object_xy - container_xy| - max(0, object_z - rim_z)
pick      - |tcp - object| - 2 max(0, LIFT_HEIGHT - lift)
goto      - |tcp - target|
rotate    - |tcp_xy - object_xy| - max(0, ROTATE_ANGLE - clockwise turn) / ROTATE_ANGLE
          - 1 if the object left the table
========  ==================================================================

Touching or moving other objects is allowed; :meth:`Task.disturbed` lists the
objects (other than the named one) that moved more than
:data:`DISTURB_DISTANCE` or turned more than :data:`DISTURB_ANGLE`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from navir_avsr.lang.grammar import CONTAINERS, OBJECTS, POSES, Command

from .errors import EnvStateError, EnvValueError
from .obs import OBJECT_NAMES, POSE_QUAT, object_row
from .robot import MAX_OPENING, Arm, pose_q, pose_tcp, solve_pose
from .scene import CONTAINER_SPECS, OBJECT_SPECS, TABLE_TOP, Cell, Layout

__all__ = [
    "LIFT_HEIGHT",
    "GOTO_CLEARANCE",
    "GOTO_TOLERANCE",
    "ROTATE_ANGLE",
    "REST_SPEED",
    "DISTURB_DISTANCE",
    "DISTURB_ANGLE",
    "HOLD_HEIGHT",
    "Outcome",
    "Task",
    "MoveTask",
    "PlaceTask",
    "PickTask",
    "GotoTask",
    "RotateTask",
    "make_task",
    "twist_about_z",
    "twists_about_z",
]

LIFT_HEIGHT = 0.10  # m, object bottom above the table for "pick"
GOTO_CLEARANCE = 0.10  # m, above an object's centre or a container's rim
GOTO_TOLERANCE = 0.02  # m
ROTATE_ANGLE = math.radians(60.0)
REST_SPEED = 0.05  # m/s, slower than this counts as resting
DISTURB_DISTANCE = 0.01  # m
DISTURB_ANGLE = math.radians(10.0)
HOLD_HEIGHT = 0.20  # m, TCP height at which place episodes start with the object held
_ON_TABLE_DZ = 0.015
_UPRIGHT_COS = math.cos(math.radians(20.0))
_TABLE_HALF = (0.6, 0.75)  # table top half-extents about (0.35, 0)
_TABLE_CENTRE = (0.35, 0.0)


@dataclass(frozen=True)
class Outcome:
    """The verdict on the current state: success, or why not."""

    success: bool
    reason: str = ""


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


_CONJUGATE = np.array([1.0, -1.0, -1.0, -1.0])


def twists_about_z(q_from, q_to) -> np.ndarray:
    """Row by row, the angle (rad, in [-pi, pi)) of the rotation from ``q_from`` to ``q_to`` about world +z.

    ``q_from`` and ``q_to`` are (N, 4) unit quaternions (w, x, y, z). The swing-twist
    decomposition of the relative world-frame rotation ``q_to * conj(q_from)``, so a ball
    that also rolls still reports only its turn about the vertical.
    """
    a = np.asarray(q_from, float) * _CONJUGATE  # conj(q_from) = (w2, x2, y2, z2); a sign flip is exact
    b = np.asarray(q_to, float)
    p = b * a  # (w1 w2, x1 x2, y1 y2, z1 z2)
    r = b * a[:, ::-1]  # (w1 z2, x1 y2, y1 x2, z1 w2)
    # the w and z of the Hamilton product b * a, each summed left to right as written out in full
    w = p[:, 0] - p[:, 1] - p[:, 2] - p[:, 3]
    z = r[:, 0] + r[:, 1] - r[:, 2] + r[:, 3]
    return np.mod(2.0 * np.arctan2(z, w) + math.pi, 2.0 * math.pi) - math.pi


def twist_about_z(q_from, q_to) -> float:
    """Angle (rad, in [-pi, pi)) of the rotation from ``q_from`` to ``q_to`` about world +z
    (one row of :func:`twists_about_z`)."""
    return float(twists_about_z(np.reshape(q_from, (1, 4)), np.reshape(q_to, (1, 4)))[0])


# Far above the rounding differences between two ways of summing 3 or 4 products (~1e-16), far below anything
# physical (m, rad).
_NEAR = 1e-9


def _disturbed_exact(now: np.ndarray, start: np.ndarray) -> bool:
    """One object's verdict of :meth:`Task.disturbed`, by the formula that defines it."""
    moved = np.linalg.norm(now[:3] - start[:3]) > DISTURB_DISTANCE
    angle = 2.0 * math.acos(min(1.0, abs(float(np.dot(now[3:], start[3:])))))
    return bool(moved or angle > DISTURB_ANGLE)


def _touching(data: mujoco.MjData, geoms_a: frozenset[int], geoms_b: frozenset[int]) -> bool:
    n = data.ncon
    if n == 0:
        return False
    g1 = data.contact.geom1[:n]
    g2 = data.contact.geom2[:n]
    for a, b in zip(g1.tolist(), g2.tolist()):
        if (a in geoms_a and b in geoms_b) or (a in geoms_b and b in geoms_a):
            return True
    return False


class Task:
    """Base class: bookkeeping shared by every verb.

    Args:
        command: the spoken command (ground truth); only the success check and
            the reward use it.
        cell: handles into the cell model.
        arm: handles of the xArm 6 in the same model.
    """

    verb: ClassVar[str]

    def __init__(self, command: Command, cell: Cell, arm: Arm):
        if command.verb != self.verb:
            raise EnvValueError(f"{type(self).__name__} cannot run a {command.verb!r} command")
        self.command = command
        self.cell = cell
        self.arm = arm
        self._left_pad = frozenset({cell.model.geom("left_pad").id})
        self._right_pad = frozenset({cell.model.geom("right_pad").id})
        self._initial_poses: np.ndarray | None = None  # Cell.object_poses at record_initial
        self._initial_rows: list[list[float]] = []  # the same, as plain floats for disturbed()
        #: Accumulated turn about +z (rad, counter-clockwise positive) of every row of
        #: :data:`~navir_env.obs.OBJECT_NAMES` since :meth:`record_initial`; ``obs["objects"][:, TURN]``.
        self.turns = np.zeros(len(OBJECT_NAMES))
        self._last_quats = np.tile([1.0, 0.0, 0.0, 0.0], (len(OBJECT_NAMES), 1))
        self._check_command()

    # -- episode -------------------------------------------------------------
    def start_pose(self, rng: np.random.Generator) -> str:
        """Named pose the arm starts from (a goto-pose target is never the start)."""
        choices = [p for p in POSES if p != self.command.location]
        return str(rng.choice(choices))

    def setup(self, data: mujoco.MjData, rng: np.random.Generator, layout: Layout) -> None:
        """Write the episode's initial state into ``data`` (layout, arm, anything task-specific)."""
        mujoco.mj_resetData(self.cell.model, data)
        self.cell.apply_layout(data, layout)
        q = pose_q(self.start_pose(rng))
        q[0] += rng.uniform(-0.1, 0.1)  # base yaw jitter keeps the gripper pointing down
        self.arm.set_state(data, q, MAX_OPENING)
        mujoco.mj_forward(self.cell.model, data)
        self._setup_task(data, rng)
        self.record_initial(data)

    def record_initial(self, data: mujoco.MjData) -> None:
        """Remember every object's pose, for rotation tracking and disturbance bookkeeping."""
        self._initial_poses = self.cell.object_poses(data)
        self._initial_rows = self._initial_poses.tolist()
        self._last_quats = self.cell.poses(data)[:, POSE_QUAT]
        self.turns = np.zeros(len(OBJECT_NAMES))

    def update(self, data: mujoco.MjData, poses: np.ndarray | None = None) -> None:
        """Per control step bookkeeping: accumulate :attr:`turns`; cheap, idempotent.

        ``poses`` is ``cell.poses(data)`` when the caller has already read it for this state.
        """
        quats = (self.cell.poses(data) if poses is None else poses)[:, POSE_QUAT]
        self.turns += twists_about_z(self._last_quats, quats)
        self._last_quats = quats

    def evaluate(self, data: mujoco.MjData) -> Outcome:
        raise NotImplementedError

    def reward(self, data: mujoco.MjData, dense: bool = False, outcome: Outcome | None = None) -> float:
        """1 on success else 0; with ``dense`` the documented shaping term is added.

        ``outcome`` is :meth:`evaluate` of this same state when the caller has it (it is not evaluated again).
        """
        if outcome is None:
            outcome = self.evaluate(data)
        r = 1.0 if outcome.success else 0.0
        return r + self._shaping(data) if dense else r

    def disturbed(self, data: mujoco.MjData) -> tuple[str, ...]:
        """Objects other than the named one that moved or turned noticeably since the start."""
        if self._initial_poses is None:
            return ()
        now = self.cell.object_poses(data)
        out = []
        # In plain floats (a few objects: cheaper than NumPy calls); a distance or an angle within _NEAR of
        # its threshold is decided by the NumPy formula instead, whose rounding defines the verdict.
        for i, (name, p, s0) in enumerate(zip(OBJECTS, now.tolist(), self._initial_rows)):
            if name == self.command.object:
                continue
            dx, dy, dz = p[0] - s0[0], p[1] - s0[1], p[2] - s0[2]
            moved = math.sqrt(dx * dx + dy * dy + dz * dz)
            angle = 2.0 * math.acos(min(1.0, abs(p[3] * s0[3] + p[4] * s0[4] + p[5] * s0[5] + p[6] * s0[6])))
            if abs(moved - DISTURB_DISTANCE) < _NEAR or abs(angle - DISTURB_ANGLE) < _NEAR:
                hit = _disturbed_exact(now[i], self._initial_poses[i])
            else:
                hit = moved > DISTURB_DISTANCE or angle > DISTURB_ANGLE
            if hit:
                out.append(name)
        return tuple(out)

    # -- hooks ---------------------------------------------------------------
    def _check_command(self) -> None:
        pass

    def _setup_task(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        pass

    def _shaping(self, data: mujoco.MjData) -> float:
        return 0.0

    # -- shared predicates ---------------------------------------------------
    def _require(self, field: str, allowed: tuple[str, ...]) -> None:
        value = getattr(self.command, field)
        if value not in allowed:
            raise EnvValueError(f"a {self.verb!r} command needs {field} in {allowed}, got {value!r}")

    def held(self, data: mujoco.MjData, name: str) -> bool:
        """The object touches both finger pads."""
        geoms = self.cell.object_geoms[name]
        return _touching(data, geoms, self._left_pad) and _touching(data, geoms, self._right_pad)

    def touches_robot(self, data: mujoco.MjData, name: str) -> bool:
        return _touching(data, self.cell.object_geoms[name], self.arm.geoms)

    def inside(self, data: mujoco.MjData, name: str, container: str) -> bool:
        """Object centre within the container's inner walls, above its floor and below its rim."""
        p = self.cell.object_pos(data, name).tolist()  # plain floats: the same arithmetic, cheaper
        c = self.cell.container_pos(data, container).tolist()
        spec = CONTAINER_SPECS[container]
        return (abs(p[0] - c[0]) <= spec.inner[0] and abs(p[1] - c[1]) <= spec.inner[1]
                and c[2] + spec.floor <= p[2] <= c[2] + spec.height)

    def rests_inside(self, data: mujoco.MjData, name: str, container: str) -> Outcome:
        if not self.inside(data, name, container):
            p = self.cell.object_pos(data, name)
            c = self.cell.container_pos(data, container)
            others = [k for k in CONTAINERS if k != container and self.inside(data, name, k)]
            if others:
                return Outcome(False, f"{name} is in the {others[0]}, not the {container}")
            return Outcome(False, f"{name} is not inside the {container} "
                                  f"({np.linalg.norm(p[:2] - c[:2]):.3f} m from its centre, {p[2]:.3f} m high)")
        if self.touches_robot(data, name):
            return Outcome(False, f"{name} is inside the {container} but still touches the gripper")
        speed = self.cell.object_speed(data, name)
        if speed > REST_SPEED:
            return Outcome(False, f"{name} is inside the {container} but still moving ({speed:.2f} m/s)")
        return Outcome(True)

    def lift(self, data: mujoco.MjData, name: str) -> float:
        """Height of the object's bottom above the table (its centre above the resting height)."""
        return float(self.cell.object_pos(data, name)[2] - TABLE_TOP - OBJECT_SPECS[name].half_height)

    def off_table(self, data: mujoco.MjData, name: str) -> bool:
        """The object's centre is beyond the table top or below its surface."""
        p = self.cell.object_pos(data, name).tolist()
        return (abs(p[0] - _TABLE_CENTRE[0]) > _TABLE_HALF[0] or abs(p[1] - _TABLE_CENTRE[1]) > _TABLE_HALF[1]
                or p[2] < TABLE_TOP)

    def on_table(self, data: mujoco.MjData, name: str) -> Outcome:
        if self.off_table(data, name):
            return Outcome(False, f"{name} fell off the table")
        for c in CONTAINERS:
            if self.inside(data, name, c):
                return Outcome(False, f"{name} is in the {c}, not on the table")
        if abs(self.lift(data, name)) > _ON_TABLE_DZ:
            return Outcome(False, f"{name} is not resting on the table ({self.lift(data, name):.3f} m off)")
        if name != "white_ball":
            quat = self.cell.object_quat(data, name)
            mat = np.zeros(9)
            mujoco.mju_quat2Mat(mat, quat)
            if mat[8] < _UPRIGHT_COS:
                return Outcome(False, f"{name} has tipped over")
        return Outcome(True)


class MoveTask(Task):
    """Move [object] into [container], starting from the object on the table."""

    verb = "move"

    def _check_command(self) -> None:
        self._require("object", OBJECTS)
        self._require("location", CONTAINERS)

    def evaluate(self, data: mujoco.MjData) -> Outcome:
        return self.rests_inside(data, self.command.object, self.command.location)

    def _shaping(self, data: mujoco.MjData) -> float:
        p = self.cell.object_pos(data, self.command.object)
        c = self.cell.container_pos(data, self.command.location)
        return float(-np.linalg.norm(self.arm.tcp_pos(data) - p) - 2.0 * np.linalg.norm(p[:2] - c[:2]))


class PlaceTask(MoveTask):
    """Place [object] in [container], starting with the object already in the gripper.

    The grasp is built directly: the arm is put (by IK) with the TCP
    :data:`HOLD_HEIGHT` above the object's layout spot, the object is put
    between the open pads with its grasp axis along the fingers, the gripper
    is commanded shut and the physics runs until the pads hold it.
    """

    verb = "place"
    settle_steps: ClassVar[int] = 150

    def _setup_task(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        name = self.command.object
        m = self.cell.model
        x, y = self.cell.object_pos(data, name)[:2]
        grip_yaw = float(rng.uniform(-math.pi / 2, math.pi / 2))  # the gripper is symmetric under a half turn
        pos = np.array([x, y, TABLE_TOP + HOLD_HEIGHT])
        q, err = solve_pose(pos, grip_yaw, q0=self.arm.q(data))
        for start in POSES:  # a start the iterated IK stalls from (1 layout in about 2000): try the named poses
            if err <= 1e-3:
                break
            q, err = min((q, err), solve_pose(pos, grip_yaw, q0=pose_q(start)), key=lambda t: t[1])
        if err > 1e-3:
            raise EnvStateError(f"place: cannot reach the hold pose above {name} ({err:.4f})")
        width = OBJECT_SPECS[name].grasp_width
        self.arm.set_state(data, q, min(MAX_OPENING, width + 0.004))
        mujoco.mj_forward(m, data)
        # object frame: y along the finger axis, z up (R_obj = R_tcp diag(-1, 1, -1))
        r_obj = self.arm.tcp_mat(data) @ np.diag([-1.0, 1.0, -1.0])
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, r_obj.ravel())
        self.cell.set_object_pose(data, name, self.arm.tcp_pos(data), quat)
        data.ctrl[self.arm.gripper_actuator] = 0.0
        for _ in range(self.settle_steps):
            mujoco.mj_step(m, data)
        if not self.held(data, name):
            raise EnvStateError(f"place: the gripper did not close on {name}")

    def _shaping(self, data: mujoco.MjData) -> float:
        p = self.cell.object_pos(data, self.command.object)
        c = self.cell.container_pos(data, self.command.location)
        rim = c[2] + CONTAINER_SPECS[self.command.location].height
        return float(-2.0 * np.linalg.norm(p[:2] - c[:2]) - max(0.0, p[2] - rim))


class PickTask(Task):
    """Pick up [object]: hold it with its bottom at least :data:`LIFT_HEIGHT` above the table."""

    verb = "pick"

    def _check_command(self) -> None:
        self._require("object", OBJECTS)

    def evaluate(self, data: mujoco.MjData) -> Outcome:
        name = self.command.object
        lift = self.lift(data, name)
        if not self.held(data, name):
            return Outcome(False, f"{name} is not held by the gripper ({lift:.3f} m above the table)")
        if lift < LIFT_HEIGHT:
            return Outcome(False, f"{name} is held but only {lift:.3f} m above the table (< {LIFT_HEIGHT} m)")
        return Outcome(True)

    def _shaping(self, data: mujoco.MjData) -> float:
        name = self.command.object
        d = np.linalg.norm(self.arm.tcp_pos(data) - self.cell.object_pos(data, name))
        return float(-d - 2.0 * max(0.0, LIFT_HEIGHT - self.lift(data, name)))


class GotoTask(Task):
    """Go to an object, a container or a named pose (see :meth:`target`)."""

    verb = "goto"

    def _check_command(self) -> None:
        c = self.command
        if (c.object is None) == (c.location is None):
            raise EnvValueError(f"a goto command needs exactly one of object or location, got {c}")
        if c.location is not None:
            self._require("location", CONTAINERS + POSES)

    def target(self, data: mujoco.MjData) -> np.ndarray:
        """TCP target: :data:`GOTO_CLEARANCE` above the object centre / container rim, or the pose's TCP."""
        c = self.command
        if c.object is not None:
            return self.cell.object_pos(data, c.object) + np.array([0.0, 0.0, GOTO_CLEARANCE])
        if c.location in CONTAINERS:
            p = self.cell.container_pos(data, c.location)
            return p + np.array([0.0, 0.0, CONTAINER_SPECS[c.location].height + GOTO_CLEARANCE])
        return pose_tcp(c.location)

    def _name(self) -> str:
        return self.command.object or self.command.location

    def evaluate(self, data: mujoco.MjData) -> Outcome:
        d = float(np.linalg.norm(self.arm.tcp_pos(data) - self.target(data)))
        if d > GOTO_TOLERANCE:
            return Outcome(False, f"TCP is {d:.3f} m from the {self._name()} target (> {GOTO_TOLERANCE} m)")
        return Outcome(True)

    def _shaping(self, data: mujoco.MjData) -> float:
        return float(-np.linalg.norm(self.arm.tcp_pos(data) - self.target(data)))


class RotateTask(Task):
    """Rotate [object] clockwise by at least :data:`ROTATE_ANGLE`, leaving it on the table."""

    verb = "rotate"

    def _check_command(self) -> None:
        self._require("object", OBJECTS)

    @property
    def turned(self) -> float:
        """Accumulated turn of the named object about +z (rad); clockwise is negative."""
        return float(self.turns[object_row(self.command.object)])

    @property
    def clockwise(self) -> float:
        """Accumulated clockwise turn (rad), seen from above."""
        return -self.turned

    def evaluate(self, data: mujoco.MjData) -> Outcome:
        self.update(data)
        name = self.command.object
        table = self.on_table(data, name)
        if not table.success:
            return table
        if self.clockwise < ROTATE_ANGLE:
            return Outcome(False, f"{name} turned {math.degrees(self.clockwise):.0f} deg clockwise "
                                  f"(< {math.degrees(ROTATE_ANGLE):.0f})")
        # Held a centimetre up, an object is within the on-table tolerance; it is
        # left on the table only once the gripper has let go.
        if self.touches_robot(data, name):
            return Outcome(False, f"{name} turned but still touches the gripper")
        return Outcome(True)

    def reward(self, data: mujoco.MjData, dense: bool = False, outcome: Outcome | None = None) -> float:
        """As :meth:`Task.reward`, always evaluating again: :meth:`evaluate` advances the turn bookkeeping, and the
        reward has always been taken after that second call."""
        return super().reward(data, dense)

    def _shaping(self, data: mujoco.MjData) -> float:
        name = self.command.object
        self.update(data)
        p = self.cell.object_pos(data, name)
        r = -float(np.linalg.norm(self.arm.tcp_pos(data)[:2] - p[:2]))
        r -= max(0.0, ROTATE_ANGLE - self.clockwise) / ROTATE_ANGLE
        if self.off_table(data, name):
            r -= 1.0
        return r


TASKS: dict[str, type[Task]] = {t.verb: t for t in (MoveTask, PlaceTask, PickTask, GotoTask, RotateTask)}


def make_task(command: Command, cell: Cell, arm: Arm) -> Task:
    """The task for a command's verb.

    Raises:
        ValueError: for a command whose verb has no task or whose arguments do not fit it.
    """
    try:
        cls = TASKS[command.verb]
    except KeyError:
        raise EnvValueError(f"no task for verb {command.verb!r}; expected one of {tuple(TASKS)}") from None
    return cls(command, cell, arm)
