"""The layout of ``NavirCellEnv``'s ``robot`` and ``objects`` observations: the one home of every index.

``obs["robot"]`` is a float32 vector of :data:`ROBOT_SIZE` (25) entries, in this order:

=======================  =====  ==============================================================
name                     size   content
=======================  =====  ==============================================================
:data:`JOINT_POS`            6  arm joint angles (rad), ``joint1`` .. ``joint6``
:data:`JOINT_VEL`            6  arm joint velocities (rad/s)
:data:`GRIPPER`              1  gripper opening, the distance between the finger pads (m)
:data:`TCP_POS`              3  TCP position (m) in the world (= robot base) frame
:data:`TCP_QUAT`             4  TCP orientation, unit quaternion (w, x, y, z)
:data:`TARGET_POS`           3  the controller's TCP target (m): where ``control="ee"``
                                is taking the TCP (it leads the TCP by up to
                                :attr:`~navir_env.robot.EELimits.lead`); with
                                ``control="joint"``, the measured TCP
:data:`TARGET_YAW`           1  the controller's yaw target (rad); with ``control="joint"``,
                                the measured yaw
:data:`GRIPPER_TARGET`       1  the commanded gripper opening (m)
=======================  =====  ==============================================================

The targets are the controller's state: actions move them, and the arm follows
them over the next steps, so what an action does depends on them. They are in
the observation so that a memoryless policy sees everything its next action
acts on.

``JOINT_POS``, ``JOINT_VEL``, ``TCP_POS``, ``TCP_QUAT`` and ``TARGET_POS`` are slices;
``GRIPPER``, ``TARGET_YAW`` and ``GRIPPER_TARGET`` are int indices, so ``robot[GRIPPER]``
is a scalar. :data:`JOINT_STATE` spans the joint angles and velocities together.

``obs["objects"]`` is a float32 array of shape :data:`OBJECTS_SHAPE` (8, 8): one
row per name of :data:`OBJECT_NAMES` (the grammar's
:data:`~navir_avsr.lang.grammar.OBJECTS` in order, then its
:data:`~navir_avsr.lang.grammar.CONTAINERS`, the box and the bin), found by
:func:`object_row`; the columns are the position (:data:`POSE_POS`, 3) and the
quaternion (:data:`POSE_QUAT`, w x y z, 4) of that body, then (:data:`TURN`) how far
it has turned about the vertical since the episode began (rad, counter-clockwise
positive, accumulated step by step so turns past half a circle count;
:class:`~navir_env.tasks.Task` keeps it). A clockwise turn is what ``rotate`` asks
for, and no single pose shows how far an object has come.

Non-finite values (a physics blow-up) read as 0 in both arrays, so an
observation always lies in the env's observation space.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from navir_avsr.lang.grammar import CONTAINERS, OBJECTS

from .errors import EnvKeyError

if TYPE_CHECKING:  # annotations only: the layout itself needs no simulator
    import mujoco

    from .robot import Arm
    from .scene import Cell

__all__ = [
    "ROBOT_FIELDS",
    "field_slices",
    "ROBOT_SIZE",
    "JOINT_POS",
    "JOINT_VEL",
    "JOINT_STATE",
    "GRIPPER",
    "TCP_POS",
    "TCP_QUAT",
    "TARGET_POS",
    "TARGET_YAW",
    "GRIPPER_TARGET",
    "OBJECT_NAMES",
    "POSE_POS",
    "POSE_QUAT",
    "POSE_SIZE",
    "TURN",
    "OBJECTS_SHAPE",
    "object_row",
    "robot_vector",
    "objects_array",
]

#: (name, size) of the blocks of ``obs["robot"]``, in order; every index below is derived from it.
ROBOT_FIELDS: tuple[tuple[str, int], ...] = (
    ("joint_pos", 6), ("joint_vel", 6), ("gripper", 1), ("tcp_pos", 3), ("tcp_quat", 4),
    ("target_pos", 3), ("target_yaw", 1), ("gripper_target", 1))


def field_slices(fields: tuple[tuple[str, int], ...]) -> dict[str, slice]:
    """The slice of each ``(name, size)`` field of a flat vector laid out in that order."""
    out, start = {}, 0
    for name, size in fields:
        out[name] = slice(start, start + size)
        start += size
    return out


_ROBOT = field_slices(ROBOT_FIELDS)
ROBOT_SIZE: int = sum(size for _, size in ROBOT_FIELDS)
JOINT_POS: slice = _ROBOT["joint_pos"]
JOINT_VEL: slice = _ROBOT["joint_vel"]
JOINT_STATE: slice = slice(JOINT_POS.start, JOINT_VEL.stop)  # the two blocks are adjacent
GRIPPER: int = _ROBOT["gripper"].start
TCP_POS: slice = _ROBOT["tcp_pos"]
TCP_QUAT: slice = _ROBOT["tcp_quat"]
TARGET_POS: slice = _ROBOT["target_pos"]
TARGET_YAW: int = _ROBOT["target_yaw"].start
GRIPPER_TARGET: int = _ROBOT["gripper_target"].start

#: Row names of ``obs["objects"]``: the grammar's objects, then its containers.
OBJECT_NAMES: tuple[str, ...] = OBJECTS + CONTAINERS
POSE_POS = slice(0, 3)
POSE_QUAT = slice(3, 7)
POSE_SIZE = POSE_QUAT.stop
TURN: int = POSE_SIZE  # the column after the pose
OBJECTS_SHAPE: tuple[int, int] = (len(OBJECT_NAMES), TURN + 1)

_ROWS = {name: i for i, name in enumerate(OBJECT_NAMES)}


def object_row(name: str) -> int:
    """The row of ``obs["objects"]`` that holds the pose of object or container ``name``.

    Raises:
        KeyError: for a name not in :data:`OBJECT_NAMES`.
    """
    try:
        return _ROWS[name]
    except KeyError:
        raise EnvKeyError(f"unknown object {name!r}; expected one of {OBJECT_NAMES}") from None


def _finite(out: np.ndarray) -> np.ndarray:
    """``out`` with every NaN and infinity set to 0, in place (what ``np.nan_to_num(..., posinf=0, neginf=0)``
    gives, without its cost when all is finite, as it almost always is)."""
    bad = ~np.isfinite(out)
    if bad.any():
        out[bad] = 0.0
    return out


def robot_vector(arm: Arm, data: mujoco.MjData, target_pos, target_yaw: float) -> np.ndarray:
    """``obs["robot"]`` for the state in ``data`` and the controller's TCP target: (:data:`ROBOT_SIZE`,)
    float32, finite, in :data:`ROBOT_FIELDS` order (the commanded opening is read from ``data.ctrl``)."""
    out = np.empty(ROBOT_SIZE, np.float32)  # each block is rounded from float64 as astype(float32) rounds
    out[JOINT_POS] = data.qpos[arm.qpos_adr]
    out[JOINT_VEL] = data.qvel[arm.qvel_adr]
    out[GRIPPER] = arm.opening(data)
    out[TCP_POS] = data.site_xpos[arm.tcp_site]
    out[TCP_QUAT] = arm.tcp_quat(data)
    out[TARGET_POS] = target_pos
    out[TARGET_YAW] = target_yaw
    out[GRIPPER_TARGET] = data.ctrl[arm.gripper_actuator]
    return _finite(out)


def objects_array(cell: Cell, data: mujoco.MjData, turns, poses: np.ndarray | None = None) -> np.ndarray:
    """``obs["objects"]`` for the state in ``data`` and each row's accumulated turn ``turns``
    (one per row): :data:`OBJECTS_SHAPE` float32, finite, rows as :func:`object_row`.

    ``poses`` is ``cell.poses(data)`` when the caller has already read it this step (it is not read again).
    """
    out = np.empty(OBJECTS_SHAPE, np.float32)
    out[:, :POSE_SIZE] = cell.poses(data) if poses is None else poses
    out[:, TURN] = turns
    return _finite(out)
