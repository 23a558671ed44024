"""What navir takes from uFactory's ``xarm-python-sdk`` (checked against 1.18.4): units, poses, ranges, codes.

The one home of these facts in navir: :mod:`agents.arm.xarm` (the driver) and
:mod:`agents.arm.fake` (the stand-in arm) read them from here, and nothing here
imports the SDK, so plans and dry runs work without it.

Poses. ``XArmAPI.set_position`` and ``get_position`` speak ``[x, y, z, roll, pitch,
yaw]`` in the arm's base frame: millimetres, and (with ``is_radian=False``, navir's
choice) degrees, the rotation being ``Rz(yaw) Ry(pitch) Rx(roll)``. The simulated
cell's TCP frame is the real one's (``assets/xarm6/xarm6.xml`` follows the URDF:
at all-zero joints the tool points straight down, which the SDK reports as roll
180, pitch 0, yaw 0), and its plans keep the tool pointing down, so a plan's
orientation is always roll :data:`DOWN_ROLL`, pitch :data:`DOWN_PITCH` and the
cell's yaw in degrees.

Return codes. Every ``set_*`` call returns an int code and every ``get_*`` call a
``(code, value)`` pair; 0 means success. ``emergency_stop()`` returns nothing. Calls
that are not motions return 0 even while the controller holds an error, so an
error shows only in ``error_code`` (and in the code of the next motion).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np

__all__ = [
    "Pose",
    "DOWN_ROLL",
    "DOWN_PITCH",
    "TCP_SPEED_RANGE",
    "TCP_ACC_RANGE",
    "ANGLE_RANGE",
    "GRIPPER_PULSE_RANGE",
    "GRIPPER_SPEED_RANGE",
    "OK",
    "HAS_ERROR",
    "NOT_CONNECTED",
    "NOT_READY",
    "OUT_OF_RANGE",
    "EMERGENCY_STOP",
    "STATE_READY",
    "STATE_STOPPED",
    "ERROR_KINEMATICS",
    "ERROR_JOINT_LIMIT",
    "ERROR_SPEED",
    "ERROR_BOUNDARY",
    "API_CODES",
    "CONTROLLER_ERRORS",
    "describe_code",
    "tcp_pose",
    "pose_target",
    "tool_down_error",
    "tcp_offset_mm",
]

#: ``[x, y, z, roll, pitch, yaw]``: mm and degrees, in the arm's base frame.
Pose = tuple[float, float, float, float, float, float]

DOWN_ROLL, DOWN_PITCH = 180.0, 0.0

#: What ``set_position`` accepts (XArm's defaults: ``tcp_speed_limit``, ``tcp_acc_limit``), mm/s and mm/s^2.
TCP_SPEED_RANGE: tuple[float, float] = (0.1, 1000.0)
TCP_ACC_RANGE: tuple[float, float] = (1.0, 50000.0)
#: What ``set_position`` takes for roll, pitch and yaw (degrees); past it the SDK's parameter check returns
#: ``OUT_OF_RANGE``.
ANGLE_RANGE: tuple[float, float] = (-180.0, 180.0)
#: The xArm Gripper's positions (pulses; 850 is fully open) and speeds (r/min) ``set_gripper_position`` takes.
GRIPPER_PULSE_RANGE: tuple[float, float] = (-10.0, 850.0)
GRIPPER_SPEED_RANGE: tuple[float, float] = (1000.0, 5000.0)

# API codes (xarm.x3.code.APIState).
OK = 0
HAS_ERROR = 1  # the controller holds an error (error_code says which)
NOT_CONNECTED = -1
NOT_READY = -2  # motion not enabled, or state not set to 0
OUT_OF_RANGE = -8
EMERGENCY_STOP = -9
#: ``state`` values: 0 is "ready to move" after ``set_state(0)``; 4 is stopped.
STATE_READY, STATE_STOPPED = 0, 4
# Controller error codes (xarm.core.config.x_code.ControllerErrorCodeMap).
ERROR_KINEMATICS = 21
ERROR_JOINT_LIMIT = 23
ERROR_SPEED = 24
ERROR_BOUNDARY = 35

API_CODES: dict[int, str] = {
    OK: "ok", HAS_ERROR: "the controller has an error", 2: "the controller has a warning",
    3: "no reply in time", 9: "not ready to move", 10: "invalid result", 11: "other error", 12: "parameter error",
    NOT_CONNECTED: "not connected", NOT_READY: "motion not enabled or state not set",
    -3: "API exception (bad parameter)", -6: "Cartesian limit", -7: "joint limit",
    OUT_OF_RANGE: "value out of range", EMERGENCY_STOP: "emergency stop", 100: "waiting for the motion timed out",
}
CONTROLLER_ERRORS: dict[int, str] = {
    1: "the emergency stop button is pushed", 2: "the control box's emergency IO is triggered",
    ERROR_KINEMATICS: "kinematic error", 22: "self-collision", ERROR_JOINT_LIMIT: "joint angle exceeds its limit",
    ERROR_SPEED: "speed exceeds its limit", 25: "planning error", 31: "collision (abnormal current)",
    ERROR_BOUNDARY: "safety boundary limit", 38: "abnormal joint angle",
}


def describe_code(code: int, error_code: int | None = None) -> str:
    """``"code 1 (the controller has an error: C35 safety boundary limit)"``: an API code, and the controller's
    error when there is one."""
    what = API_CODES.get(int(code), "unknown code")
    text = f"code {int(code)} ({what}"
    if error_code:
        text += f": C{int(error_code)} {CONTROLLER_ERRORS.get(int(error_code), 'controller error')}"
    return text + ")"


def tcp_pose(pos_mm: Sequence[float], yaw_rad: float) -> Pose:
    """The SDK pose of a tool-down TCP at ``pos_mm`` (base frame) turned by ``yaw_rad`` about +z."""
    x, y, z = (float(v) for v in pos_mm)
    return (x, y, z, DOWN_ROLL, DOWN_PITCH, math.degrees(float(yaw_rad)))


def tool_down_error(pose: Sequence[float]) -> float:
    """How far (degrees) ``pose``'s tool axis is from pointing straight down (roll 180, pitch 0)."""
    roll, pitch = math.radians(pose[3]), math.radians(pose[4])
    # z of the tool axis (third column of Rz(yaw) Ry(pitch) Rx(roll)) is cos(pitch) cos(roll); down is -1
    return math.degrees(math.acos(max(-1.0, min(1.0, -math.cos(pitch) * math.cos(roll)))))


def pose_target(pose: Sequence[float]) -> tuple[np.ndarray, float]:
    """A tool-down SDK pose as the cell's target: (position (3,) in mm, yaw in rad about +z).

    The yaw is the heading of the TCP x axis (the first column of ``Rz(yaw) Ry(pitch) Rx(roll)``),
    as the cell measures it; meaningful for poses :func:`tool_down_error` finds close to down.
    """
    pitch, yaw = math.radians(pose[4]), math.radians(pose[5])
    return np.asarray(pose[:3], float), math.atan2(math.sin(yaw) * math.cos(pitch), math.cos(yaw) * math.cos(pitch))


@lru_cache(maxsize=1)
def tcp_offset_mm() -> Pose:
    """The cell's TCP in the flange frame as the SDK's ``tcp_offset``: ``[x, y, z, roll, pitch, yaw]`` (mm, deg).

    Read from the ``tcp`` site of ``assets/xarm6/xarm6.xml``; the real arm's TCP offset must be
    set to it (``set_tcp_offset``), or every target would put the flange, not the fingertips, there.
    """
    import mujoco

    from navir_env.api import robot_model

    m = robot_model()
    site = m.site("tcp")
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(site.quat, float))
    mat = mat.reshape(3, 3)
    roll = math.degrees(math.atan2(mat[2, 1], mat[2, 2]))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, -mat[2, 0]))))
    yaw = math.degrees(math.atan2(mat[1, 0], mat[0, 0]))
    x, y, z = (float(v) * 1000.0 for v in site.pos)
    return (x, y, z, roll, pitch, yaw)
