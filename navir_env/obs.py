"""The layout of ``NavirCellEnv``'s ``robot`` and ``objects`` observations: the one home of every index.

``obs["robot"]`` is a float32 vector of :data:`ROBOT_SIZE` (20) entries, in this order:

==============  =====  =========================================================
name            size   content
==============  =====  =========================================================
:data:`JOINT_POS`   6  arm joint angles (rad), ``joint1`` .. ``joint6``
:data:`JOINT_VEL`   6  arm joint velocities (rad/s)
:data:`GRIPPER`     1  gripper opening, the distance between the finger pads (m)
:data:`TCP_POS`     3  TCP position (m) in the world (= robot base) frame
:data:`TCP_QUAT`    4  TCP orientation, unit quaternion (w, x, y, z)
==============  =====  =========================================================

``JOINT_POS``, ``JOINT_VEL``, ``TCP_POS`` and ``TCP_QUAT`` are slices;
``GRIPPER`` is an int index, so ``robot[GRIPPER]`` is a scalar.
:data:`JOINT_STATE` spans the joint angles and velocities together.

``obs["objects"]`` is a float32 array of shape :data:`OBJECTS_SHAPE` (8, 7): one
row per name of :data:`OBJECT_NAMES` (the grammar's
:data:`~navir_avsr.lang.grammar.OBJECTS` in order, then its
:data:`~navir_avsr.lang.grammar.CONTAINERS`, the box and the bin), found by
:func:`object_row`; the columns are the position (:data:`POSE_POS`, 3) and the
quaternion (:data:`POSE_QUAT`, w x y z, 4) of that body.

Non-finite values (a physics blow-up) read as 0 in both arrays, so an
observation always lies in the env's observation space.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from navir_avsr.lang.grammar import CONTAINERS, OBJECTS

if TYPE_CHECKING:  # annotations only: the layout itself needs no simulator
    import mujoco

    from .robot import Arm
    from .scene import Cell

__all__ = [
    "ROBOT_FIELDS",
    "ROBOT_SIZE",
    "JOINT_POS",
    "JOINT_VEL",
    "JOINT_STATE",
    "GRIPPER",
    "TCP_POS",
    "TCP_QUAT",
    "OBJECT_NAMES",
    "POSE_POS",
    "POSE_QUAT",
    "POSE_SIZE",
    "OBJECTS_SHAPE",
    "object_row",
    "robot_vector",
    "objects_array",
]

#: (name, size) of the blocks of ``obs["robot"]``, in order; every index below is derived from it.
ROBOT_FIELDS: tuple[tuple[str, int], ...] = (
    ("joint_pos", 6), ("joint_vel", 6), ("gripper", 1), ("tcp_pos", 3), ("tcp_quat", 4))


def _blocks(fields: tuple[tuple[str, int], ...]) -> dict[str, slice]:
    out, start = {}, 0
    for name, size in fields:
        out[name] = slice(start, start + size)
        start += size
    return out


_ROBOT = _blocks(ROBOT_FIELDS)
ROBOT_SIZE: int = sum(size for _, size in ROBOT_FIELDS)
JOINT_POS: slice = _ROBOT["joint_pos"]
JOINT_VEL: slice = _ROBOT["joint_vel"]
JOINT_STATE: slice = slice(JOINT_POS.start, JOINT_VEL.stop)  # the two blocks are adjacent
GRIPPER: int = _ROBOT["gripper"].start
TCP_POS: slice = _ROBOT["tcp_pos"]
TCP_QUAT: slice = _ROBOT["tcp_quat"]

#: Row names of ``obs["objects"]``: the grammar's objects, then its containers.
OBJECT_NAMES: tuple[str, ...] = OBJECTS + CONTAINERS
POSE_POS = slice(0, 3)
POSE_QUAT = slice(3, 7)
POSE_SIZE = POSE_QUAT.stop
OBJECTS_SHAPE: tuple[int, int] = (len(OBJECT_NAMES), POSE_SIZE)

_ROWS = {name: i for i, name in enumerate(OBJECT_NAMES)}


def object_row(name: str) -> int:
    """The row of ``obs["objects"]`` that holds the pose of object or container ``name``.

    Raises:
        KeyError: for a name not in :data:`OBJECT_NAMES`.
    """
    try:
        return _ROWS[name]
    except KeyError:
        raise KeyError(f"unknown object {name!r}; expected one of {OBJECT_NAMES}") from None


def _finite32(x: np.ndarray) -> np.ndarray:
    return np.nan_to_num(x.astype(np.float32), posinf=0.0, neginf=0.0)


def robot_vector(arm: Arm, data: mujoco.MjData) -> np.ndarray:
    """``obs["robot"]`` for the state in ``data``: (:data:`ROBOT_SIZE`,) float32, finite, in :data:`ROBOT_FIELDS`
    order."""
    parts = {"joint_pos": arm.q(data), "joint_vel": arm.qd(data), "gripper": [arm.opening(data)],
             "tcp_pos": arm.tcp_pos(data), "tcp_quat": arm.tcp_quat(data)}
    return _finite32(np.concatenate([parts[name] for name, _ in ROBOT_FIELDS]))


def objects_array(cell: Cell, data: mujoco.MjData) -> np.ndarray:
    """``obs["objects"]`` for the state in ``data``: :data:`OBJECTS_SHAPE` float32, finite, rows as
    :func:`object_row`."""
    return _finite32(cell.poses(data))
