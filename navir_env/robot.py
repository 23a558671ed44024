"""The xArm 6: handles into a model, named poses, and an end-effector controller.

:class:`Arm` finds the arm's joints, actuators, gripper and ``tcp`` site by name
in any model that contains ``assets/xarm6/xarm6.xml`` unprefixed (the robot on
its own or the whole cell), so the same code drives the cell and the IK model.

:class:`EEController` turns end-effector deltas (dx, dy, dz, dyaw, gripper)
into joint position targets with mink differential IK. It keeps the gripper
pointing down, integrates IK from its own commanded configuration (so gravity
sag or a blocked arm does not make the target wander) and holds the target
close to the measured TCP so a blocked arm cannot wind up.

Named poses (``home``, ``up``, ``ready``, the grammar's :data:`POSES`) are the
keyframes of ``xarm6.xml``; their TCP positions are computed from them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import mink
import mujoco
import numpy as np

from navir_avsr.lang.grammar import POSES

from .errors import EnvKeyError
from .ik import DiffIK
from .scene import TABLE_TOP, asset_path

__all__ = [
    "ARM_JOINTS",
    "FINGER_JOINTS",
    "MAX_OPENING",
    "MAX_JOINT_SPEED",
    "REACH",
    "TCP_FLOOR",
    "DOWN",
    "Arm",
    "EEController",
    "EELimits",
    "integrate_target",
    "robot_model",
    "pose_q",
    "pose_tcp",
    "down_rotation",
    "solve_pose",
]

ARM_JOINTS: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 7))
FINGER_JOINTS: tuple[str, ...] = ("left_finger", "right_finger")
MAX_OPENING = 0.085  # m, xArm gripper stroke
MAX_JOINT_SPEED = 2.14  # rad/s, every xArm 6 joint
#: m, the xArm 6's reach (uFactory's datasheet: 700 mm): a calibration's positions are bounded by it on each axis
#: (agents.arm.calibration), and the controller's box runs out to it in x.
REACH = 0.70
#: m, how far above the table top the TCP must stay: the finger pads reach 2 cm past it, and a millimetre to spare.
TCP_FLOOR = 0.021
DOWN = np.diag([1.0, -1.0, -1.0])  # tcp frame with the tool z axis pointing at the table, yaw 0


def down_rotation(yaw: float) -> np.ndarray:
    """TCP orientation pointing down with the finger axis turned by ``yaw`` about +z."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ DOWN


@lru_cache(maxsize=1)
def _robot_xml_path() -> str:
    return str(asset_path("xarm6", "xarm6.xml"))


def robot_model() -> mujoco.MjModel:
    """The xArm 6 with its gripper alone (used for IK and named-pose kinematics)."""
    return mujoco.MjModel.from_xml_path(_robot_xml_path())


@lru_cache(maxsize=1)
def _pose_table() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    m = robot_model()
    d = mujoco.MjData(m)
    table = {}
    for name in POSES:
        mujoco.mj_resetDataKeyframe(m, d, m.key(name).id)
        mujoco.mj_kinematics(m, d)
        table[name] = (d.qpos[:6].copy(), d.site("tcp").xpos.copy())
    return table


def pose_q(name: str) -> np.ndarray:
    """Arm joint angles (6,) of a named pose.

    Raises:
        KeyError: for a name not in :data:`POSES`.
    """
    if name not in POSES:
        raise EnvKeyError(f"unknown pose {name!r}; expected one of {POSES}")
    return _pose_table()[name][0].copy()


def pose_tcp(name: str) -> np.ndarray:
    """TCP position (3,) of a named pose, in the world (= robot base) frame."""
    if name not in POSES:
        raise EnvKeyError(f"unknown pose {name!r}; expected one of {POSES}")
    return _pose_table()[name][1].copy()


class Arm:
    """Indices of the xArm 6 in a model, and reads/writes of its state.

    Args:
        model: any model containing the xArm 6 under its own (unprefixed) names.
    """

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        jids = [model.joint(n).id for n in ARM_JOINTS]
        self.qpos_adr = np.array([model.jnt_qposadr[j] for j in jids])
        self.qvel_adr = np.array([model.jnt_dofadr[j] for j in jids])
        self.finger_qpos_adr = np.array([model.jnt_qposadr[model.joint(n).id] for n in FINGER_JOINTS])
        self.finger_qvel_adr = np.array([model.jnt_dofadr[model.joint(n).id] for n in FINGER_JOINTS])
        self.actuator_ids = np.array([model.actuator(n).id for n in ARM_JOINTS])
        self.gripper_actuator = model.actuator("gripper").id
        self.tcp_site = model.site("tcp").id
        self.lower = model.jnt_range[jids, 0].copy()
        self.upper = model.jnt_range[jids, 1].copy()
        self.finger_bodies = frozenset(model.body(n).id for n in FINGER_JOINTS)
        self.pad_geoms = frozenset(model.geom(n).id for n in ("left_pad", "right_pad"))
        base = model.body("link_base").id
        robot_bodies = np.flatnonzero(model.body_rootid == base)
        self.geoms = frozenset(np.flatnonzero(np.isin(model.geom_bodyid, robot_bodies)).tolist())

    # -- reading -------------------------------------------------------------
    def q(self, data: mujoco.MjData) -> np.ndarray:
        return data.qpos[self.qpos_adr]  # indexing by an array copies

    def qd(self, data: mujoco.MjData) -> np.ndarray:
        return data.qvel[self.qvel_adr]

    def tcp_pos(self, data: mujoco.MjData) -> np.ndarray:
        return data.site_xpos[self.tcp_site].copy()

    def tcp_mat(self, data: mujoco.MjData) -> np.ndarray:
        return data.site_xmat[self.tcp_site].reshape(3, 3).copy()

    def tcp_quat(self, data: mujoco.MjData) -> np.ndarray:
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[self.tcp_site])
        return quat

    def tcp_yaw(self, data: mujoco.MjData) -> float:
        """Heading of the TCP x axis in the table plane (the yaw of :func:`down_rotation`)."""
        x = data.site_xmat[self.tcp_site].reshape(3, 3)[:, 0]
        return math.atan2(x[1], x[0])

    def opening(self, data: mujoco.MjData) -> float:
        """Distance between the finger pads (m)."""
        return float(data.qpos[self.finger_qpos_adr].sum())

    # -- writing -------------------------------------------------------------
    def set_state(self, data: mujoco.MjData, q, opening: float = MAX_OPENING) -> None:
        """Put the arm at ``q`` (6,) with the given gripper opening, at rest and commanded to stay.

        Call ``mj_forward`` afterwards.
        """
        q = np.asarray(q, float)
        data.qpos[self.qpos_adr] = q
        data.qvel[self.qvel_adr] = 0.0
        data.qpos[self.finger_qpos_adr] = opening / 2
        data.qvel[self.finger_qvel_adr] = 0.0
        data.ctrl[self.actuator_ids] = q
        data.ctrl[self.gripper_actuator] = opening

    def set_pose(self, data: mujoco.MjData, name: str, opening: float = MAX_OPENING) -> None:
        """Put the arm at a named pose (see :func:`pose_q`)."""
        self.set_state(data, pose_q(name), opening)


@dataclass(frozen=True)
class EELimits:
    """Per-step action scale and the TCP workspace of :class:`EEController`.

    Attributes:
        step_pos: metres per control step at action 1.
        step_yaw: radians per control step at action 1.
        lower, upper: TCP workspace box (m). The lower z keeps the finger pads
            (which reach 2 cm past the TCP) just above the table (:data:`TCP_FLOOR`);
            the far x is the arm's :data:`REACH`.
        lead: how far the target may run ahead of the measured TCP (m).
    """

    step_pos: float = 0.02
    step_yaw: float = 0.10
    lower: tuple[float, float, float] = (0.12, -0.55, TABLE_TOP + TCP_FLOOR)
    upper: tuple[float, float, float] = (REACH, 0.55, 0.62)
    lead: float = 0.04


def integrate_target(target_pos, target_yaw: float, action, tcp, limits: EELimits) -> tuple[np.ndarray, float]:
    """The TCP target after one action: how :meth:`EEController.step` moves its target.

    The action is clipped to [-1, 1]; only its first four entries (dx, dy, dz, dyaw) are
    read. The position moves by ``action[:3] * limits.step_pos``, is then held within
    ``limits.lead`` of the measured ``tcp`` on each axis (so a blocked arm cannot wind the
    target up) and clipped to the workspace box ``limits.lower .. limits.upper``. The yaw
    moves by ``action[3] * limits.step_yaw`` and is clipped (not wrapped) to [-pi, pi].
    Code that models the controller (the scripted expert keeps its own copy of the target)
    calls this same function, so its model matches the controller bit for bit.

    Args:
        target_pos: the current target position (3,), m.
        target_yaw: the current target yaw, rad.
        action: the action (at least 4 entries).
        tcp: the measured TCP position (3,), m.
        limits: action scale, lead and workspace.

    Returns:
        (new target position (3,) float64, new target yaw); the inputs are not modified.
    """
    # In plain floats, element by element: the same IEEE operations as NumPy's, without a dozen small-array calls.
    a = [min(max(x, -1.0), 1.0) for x in np.asarray(action, float)[:4].tolist()]
    tcp = np.asarray(tcp, float).tolist()
    target = np.asarray(target_pos, float).tolist()
    step, lead = limits.step_pos, limits.lead
    pos = [min(max(min(max(t + ai * step, c - lead), c + lead), lo), hi)
           for t, ai, c, lo, hi in zip(target, a, tcp, limits.lower, limits.upper)]
    yaw = min(max(target_yaw + a[3] * limits.step_yaw, -math.pi), math.pi)
    return np.array(pos), float(yaw)


def _clip(x: np.ndarray, lo, hi) -> np.ndarray:
    """``np.clip(x, lo, hi)`` for ``lo <= hi`` (the same values, NaN included), without its Python overhead."""
    return np.minimum(np.maximum(x, lo), hi)


class EEController:
    """Differential-IK end-effector control of the xArm 6 with mink.

    Each :meth:`step` moves an internal TCP target by the scaled action, solves
    one QP (``FrameTask`` on ``tcp`` + ``PostureTask``, configuration and
    velocity limits, ``daqp``) over the control period, integrates it and
    returns the arm's joint position targets and the gripper opening target.
    The QP is ``mink.solve_ik``'s, solved by :class:`~navir_env.ik.DiffIK` (the
    same numbers; its constant parts built once), so the task costs and the limits
    are fixed at construction.

    Args:
        arm: handles into the simulated model.
        control_dt: seconds per control step (the IK integration step).
        limits: action scale and workspace.
        posture: joint configuration the null-space regulariser pulls towards
            (default: the ``ready`` pose).
    """

    def __init__(self, arm: Arm, control_dt: float, limits: EELimits = EELimits(), posture=None):
        self.arm = arm
        self.dt = float(control_dt)
        self.limits = limits
        self._lower = np.array(limits.lower)
        self._upper = np.array(limits.upper)
        self.ik_model = robot_model()
        self.configuration = mink.Configuration(self.ik_model)
        self._ik_arm = Arm(self.ik_model)
        self.tcp_task = mink.FrameTask("tcp", "site", position_cost=1.0, orientation_cost=0.5, lm_damping=1e-3)
        self.posture_task = mink.PostureTask(self.ik_model, cost=1e-3)
        self._posture = np.concatenate([pose_q("ready") if posture is None else np.asarray(posture, float),
                                        [MAX_OPENING / 2] * 2])
        self.posture_task.set_target(self._posture)
        self.ik_limits = [
            mink.ConfigurationLimit(self.ik_model),
            mink.VelocityLimit(self.ik_model, {n: MAX_JOINT_SPEED for n in ARM_JOINTS}),
        ]
        # mink.solve_ik(configuration, [tcp_task, posture_task], dt, "daqp", damping=1e-3, limits=ik_limits),
        # bit for bit, at a third of its cost (navir_env.ik)
        self._ik = DiffIK(self.ik_model, self.tcp_task, self.posture_task, self.ik_limits, self.dt, damping=1e-3)
        self._ik_q = np.full(self.ik_model.nq, MAX_OPENING / 2)  # fingers open; the arm's 6 entries set per solve
        self._target = _DownPose()
        self.target_pos = np.zeros(3)
        self.target_yaw = 0.0
        self.q_cmd = np.zeros(6)
        self.opening_cmd = MAX_OPENING

    def reset(self, data: mujoco.MjData) -> None:
        """Start from the measured state: target = current TCP, command = current joints."""
        self.q_cmd = self.arm.q(data)
        self.target_pos = np.clip(self.arm.tcp_pos(data), self._lower, self._upper)
        self.target_yaw = self.arm.tcp_yaw(data)
        self.opening_cmd = float(data.ctrl[self.arm.gripper_actuator])

    def set_target(self, pos, yaw: float) -> None:
        """Set an absolute TCP target (used by scripted policies and tests)."""
        self.target_pos = np.clip(np.asarray(pos, float), self._lower, self._upper)
        self.target_yaw = float(yaw)

    def step(self, data: mujoco.MjData, action) -> tuple[np.ndarray, float]:
        """Apply one action (5,) in [-1, 1]: dx, dy, dz, dyaw, gripper (-1 closed .. 1 open).

        The target moves as :func:`integrate_target` says, then one IK step (:meth:`solve`) follows it.

        Returns:
            (arm joint targets (6,), gripper opening target in m). Also writes
            them into ``data.ctrl``.
        """
        a = _clip(np.asarray(action, float), -1.0, 1.0)
        self.target_pos, self.target_yaw = integrate_target(self.target_pos, self.target_yaw, a,
                                                            self.arm.tcp_pos(data), self.limits)
        self.opening_cmd = float((a[4] + 1.0) / 2.0 * MAX_OPENING)
        self.solve(data)
        data.ctrl[self.arm.actuator_ids] = self.q_cmd
        data.ctrl[self.arm.gripper_actuator] = self.opening_cmd
        return self.q_cmd.copy(), self.opening_cmd

    def solve(self, data: mujoco.MjData) -> np.ndarray:
        """One differential-IK step from the commanded configuration towards the target."""
        # Re-anchor on the measured joints when the command has run far ahead
        # (arm blocked by a contact), so releasing it does not cause a jump.
        q_meas = self.arm.q(data)
        self.q_cmd = q_meas + _clip(self.q_cmd - q_meas, -0.15, 0.15)
        q = self._ik_q
        q[self._ik_arm.qpos_adr] = self.q_cmd
        self.configuration.update(q)
        self.tcp_task.transform_target_to_world = self._target(self.target_pos, self.target_yaw)  # a fresh SE3
        try:
            v = self._ik.solve(self.configuration)
        except mink.NoSolutionFound:
            return self.q_cmd  # hold the last command rather than crash an episode
        q_next = self.configuration.integrate(v, self.dt)
        self.q_cmd = _clip(q_next[self._ik_arm.qpos_adr], self.arm.lower, self.arm.upper)
        return self.q_cmd


class _DownPose:
    """``SE3.from_rotation_and_translation(SO3.from_matrix(down_rotation(yaw)), pos)``, the same numbers,
    with the quaternion of the last yaw kept (a target often moves without turning)."""

    def __init__(self) -> None:
        self._yaw: float | None = None
        self._wxyz = np.empty(4)

    def __call__(self, pos: np.ndarray, yaw: float) -> mink.SE3:
        if yaw != self._yaw:
            mujoco.mju_mat2Quat(self._wxyz, down_rotation(yaw).ravel())  # what SO3.from_matrix does
            self._yaw = yaw
        return mink.SE3(wxyz_xyz=np.concatenate([self._wxyz, pos]))


class _PoseSolver:
    """Iterated mink IK on the robot model, for placing the arm at a pose (not for control)."""

    def __init__(self) -> None:
        self.model = robot_model()
        self.configuration = mink.Configuration(self.model)
        self.arm = Arm(self.model)
        self.task = mink.FrameTask("tcp", "site", position_cost=1.0, orientation_cost=1.0)
        self.posture = mink.PostureTask(self.model, cost=1e-3)
        self.limits = [mink.ConfigurationLimit(self.model)]
        self.ik = DiffIK(self.model, self.task, self.posture, self.limits, 0.1, damping=1e-3)  # = mink.solve_ik

    def __call__(self, pos, yaw: float, q0, iters: int, tol: float) -> tuple[np.ndarray, float]:
        q = np.concatenate([q0, [MAX_OPENING / 2] * 2])
        self.configuration.update(q)
        self.posture.set_target(q)
        self.task.set_target(mink.SE3.from_rotation_and_translation(
            mink.SO3.from_matrix(down_rotation(yaw)), np.asarray(pos, float)))
        err = np.inf
        for _ in range(iters):
            e = self.task.compute_error(self.configuration)
            err = float(np.linalg.norm(e[:3]) + 0.1 * np.linalg.norm(e[3:]))
            if err < tol:
                break
            v = self.ik.solve(self.configuration)
            self.configuration.integrate_inplace(v, 0.1)
        return self.configuration.q[self.arm.qpos_adr].copy(), err


@lru_cache(maxsize=1)
def _pose_solver() -> _PoseSolver:
    return _PoseSolver()


def solve_pose(pos, yaw: float = 0.0, q0=None, iters: int = 200, tol: float = 1e-4) -> tuple[np.ndarray, float]:
    """Joint angles that put the TCP at ``pos`` pointing down with ``yaw``.

    Args:
        pos: TCP position (3,) in the world frame.
        yaw: finger-axis heading (see :func:`down_rotation`).
        q0: start configuration (default: ``ready``); IK stays on its branch.
        iters, tol: iteration cap and the error (m, plus 0.1 m/rad of orientation) to stop at.

    Returns:
        (q (6,), remaining error); check the error, unreachable targets are not raised.
    """
    q0 = pose_q("ready") if q0 is None else np.asarray(q0, float)
    return _pose_solver()(pos, yaw, q0, iters, tol)
