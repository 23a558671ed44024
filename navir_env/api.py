"""The cell's public face for the layers above it (agents, tools): what they may know of the cell.

Policies, the experts, the arm bridge and the recorders need the observation layout, the cell's
geometry and the arm's limits and kinematics. They import them from here, never from
:mod:`navir_env.obs`, :mod:`navir_env.scene`, :mod:`navir_env.robot` or :mod:`navir_env.ik`
directly (an import-linter contract in pyproject.toml), so those modules can change inside as
long as these names keep their meaning. Each name is defined, and documented, in its own module.

The observation (:mod:`navir_env.obs`):
    ``ROBOT_SIZE``, ``OBJECTS_SHAPE``: the shapes of ``obs["robot"]`` and ``obs["objects"]``;
    ``JOINT_POS``, ``JOINT_STATE``, ``GRIPPER``, ``GRIPPER_TARGET``, ``TCP_POS``, ``TCP_QUAT``,
    ``TARGET_POS``, ``TARGET_YAW``: slices of ``obs["robot"]``;
    ``POSE_POS``, ``POSE_QUAT``, ``TURN``: slices of a row of ``obs["objects"]``;
    ``object_row`` (an object's or container's row), ``field_slices`` (every field by name).

The cell (:mod:`navir_env.scene`):
    ``OBJECTS``, ``OBJECT_SPECS``, ``CONTAINER_SPECS``: what is on the table and its sizes;
    ``TABLE_TOP``, ``TABLE_CENTRE``, ``TABLE_HALF``: the table; ``Layout`` and ``check_layout``:
    where things stand; ``CAMERAS``; ``asset_path`` (the MJCF files).

The arm (:mod:`navir_env.robot`):
    ``EELimits`` (the end-effector action's scale and workspace), ``MAX_OPENING``,
    ``MAX_JOINT_SPEED``, ``REACH``, ``TCP_FLOOR``; ``Arm`` (the model's handles),
    ``robot_model``, ``pose_q``, ``pose_tcp``, ``solve_pose``, ``integrate_target``: its
    kinematics, as the env uses them.
"""

from .obs import (
    GRIPPER,
    GRIPPER_TARGET,
    JOINT_POS,
    JOINT_STATE,
    OBJECTS_SHAPE,
    POSE_POS,
    POSE_QUAT,
    ROBOT_SIZE,
    TARGET_POS,
    TARGET_YAW,
    TCP_POS,
    TCP_QUAT,
    TURN,
    field_slices,
    object_row,
)
from .robot import (
    MAX_JOINT_SPEED,
    MAX_OPENING,
    REACH,
    TCP_FLOOR,
    Arm,
    EELimits,
    integrate_target,
    pose_q,
    pose_tcp,
    robot_model,
    solve_pose,
)
from .scene import (
    CAMERAS,
    CONTAINER_SPECS,
    OBJECT_SPECS,
    OBJECTS,
    TABLE_CENTRE,
    TABLE_HALF,
    TABLE_TOP,
    Layout,
    asset_path,
    check_layout,
)

__all__ = [
    "ROBOT_SIZE", "OBJECTS_SHAPE", "JOINT_POS", "JOINT_STATE", "GRIPPER", "GRIPPER_TARGET", "TCP_POS", "TCP_QUAT",
    "TARGET_POS", "TARGET_YAW", "POSE_POS", "POSE_QUAT", "TURN", "object_row", "field_slices",
    "OBJECTS", "OBJECT_SPECS", "CONTAINER_SPECS", "TABLE_TOP", "TABLE_CENTRE", "TABLE_HALF", "Layout", "check_layout",
    "CAMERAS", "asset_path",
    "EELimits", "MAX_OPENING", "MAX_JOINT_SPEED", "REACH", "TCP_FLOOR", "Arm", "robot_model", "pose_q", "pose_tcp",
    "solve_pose", "integrate_target",
]
