"""``FakeXArm``: a stand-in for ``xarm.wrapper.XArmAPI`` that records every call and enforces the cell's limits.

It has the SDK's method and property names, argument names and return
conventions (:mod:`agents.arm.sdk`: an int code from ``set_*``, ``(code, value)``
from ``get_*``, 0 for success, nothing from ``emergency_stop``), and behaves as an
xArm 6 standing in the calibrated cell:

- a call on a closed connection returns ``NOT_CONNECTED`` (-1); a motion before
  ``motion_enable(True)`` / ``set_state(0)``, or after ``emergency_stop()``, returns
  ``NOT_READY`` (-2); while the controller holds an error every motion returns
  ``HAS_ERROR`` (1) until ``clean_error()``;
- the limits are its own, checked here and not by :mod:`agents.arm.safety` (so a
  checker bug cannot hide behind them): a target outside the workspace box (C35), one no
  joint angles within the MJCF's ranges reach with the tool down (C23), a speed or
  acceleration past the calibration's maximum (C24) and a gripper position outside
  the calibrated range each record a violation, put the controller in that error,
  stop it (state 4) and return ``HAS_ERROR``; angles outside ``ANGLE_RANGE`` (+-180 deg)
  return ``OUT_OF_RANGE`` (-8), as the SDK's own parameter check does;
- the gripper is a device of its own: it takes positions whatever the arm's state, as
  the SDK sends them;
- it moves at once (no timing), so ``wait=True`` returns when the "motion" is done.

Faults to rehearse: ``fail_on=("set_position", 3)`` makes the third
``set_position`` fail as a collision would (C31, ``HAS_ERROR``); ``drop_on`` closes the
connection at that call (it and every later call return ``NOT_CONNECTED``);
``raise_on`` makes that call raise ``ConnectionResetError``, as a broken socket can.
A fault names one of :data:`METHODS` (the SDK calls the fake has) and a call number from 1;
anything else is refused (:func:`check_fault`, :class:`FaultSpecError`), so a misspelt
rehearsal cannot pass for a run in which the fault was survived.

Every method call is appended to :attr:`calls` (method, arguments, return), every
broken limit to :attr:`violations`.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .calibration import Calibration
from .errors import ArmError
from .sdk import (
    ANGLE_RANGE,
    ERROR_BOUNDARY,
    ERROR_JOINT_LIMIT,
    ERROR_SPEED,
    HAS_ERROR,
    NOT_CONNECTED,
    NOT_READY,
    OK,
    OUT_OF_RANGE,
    STATE_READY,
    STATE_STOPPED,
    pose_target,
    tcp_offset_mm,
    tool_down_error,
)

__all__ = ["FakeXArm", "COLLISION_ERROR", "METHODS", "FaultSpecError", "check_fault"]

#: The controller error an injected ``fail_on`` fault raises (C31, collision caused abnormal current).
COLLISION_ERROR = 31
_REACH_TOL_M = 1e-3
_DOWN_TOL_DEG = 0.5

#: The SDK methods the fake has: every call of one is recorded and counted, so a fault can be put on any of them.
METHODS: tuple[str, ...] = (
    "connect", "disconnect", "motion_enable", "set_mode", "set_state", "clean_error", "clean_warn",
    "get_err_warn_code", "emergency_stop", "get_position", "get_servo_angle", "get_gripper_position",
    "set_position", "set_gripper_mode", "set_gripper_enable", "set_gripper_speed", "set_gripper_position",
)


class FaultSpecError(ArmError, ValueError):
    """A fault the fake cannot rehearse: a method it does not have (the message names the ones it has), or a call
    number that is not a whole number from 1."""


def check_fault(kind: str, fault: tuple[str, int] | None) -> tuple[str, int] | None:
    """``fault`` (``(method, n)`` or None) as given, once it is one the fake can stage; ``kind`` (``"fail_on"``,
    ...) names it in the error.

    Raises:
        FaultSpecError: ``method`` is not one of :data:`METHODS` (a close spelling is suggested), or ``n`` is not
            a whole number >= 1: such a fault would never fire, and the run would report a survived fault.
    """
    if fault is None:
        return None
    method, n = fault
    if method not in METHODS:
        close = difflib.get_close_matches(str(method), METHODS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise FaultSpecError(f"{kind}: the fake xArm has no method {method!r}{hint}; its methods are "
                             f"{', '.join(METHODS)}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise FaultSpecError(f"{kind}: the call number must be a whole number from 1, got {n!r}")
    return method, n


class FakeXArm:
    """See the module docstring.

    Args:
        port: the host (recorded only).
        is_radian: the default unit of roll / pitch / yaw, as the SDK's.
        do_not_open: start disconnected until :meth:`connect`.
        calibration: the cell whose workspace box, speed limits and gripper range the fake enforces.
        start_pose: where the TCP starts (default: the calibration's ``home``).
        tcp_offset: what :attr:`tcp_offset` reports (default: the cell's TCP).
        error_code: a controller error present from the start.
        fail_on, drop_on, raise_on: ``(method, n)``: the n-th call (1-based) of that method fails (see the
            module docstring).

    Raises:
        FaultSpecError: a fault on a method the fake does not have, or a call number below 1 (:func:`check_fault`).
    """

    def __init__(self, port: str | None = None, is_radian: bool = False, do_not_open: bool = False, *,
                 calibration: Calibration, start_pose: Sequence[float] | None = None,
                 tcp_offset: Sequence[float] | None = None, error_code: int = 0,
                 fail_on: tuple[str, int] | None = None, drop_on: tuple[str, int] | None = None,
                 raise_on: tuple[str, int] | None = None, **kwargs: Any):
        # checked first: a fault that can never fire must not get as far as a run
        faults = {kind: check_fault(f"{kind}_on", f) for kind, f in (("fail", fail_on), ("drop", drop_on),
                                                                     ("raise", raise_on))}
        from navir_env.api import Arm, pose_q, robot_model, solve_pose

        self.port = port
        self.calibration = calibration
        self.calls: list[dict[str, Any]] = []
        self.violations: list[dict[str, Any]] = []
        self._solve = solve_pose
        self._arm = Arm(robot_model())
        self._default_is_radian = bool(is_radian)
        self._connected = not do_not_open
        self._enabled = False
        self._state = STATE_STOPPED
        self._mode = 0
        self._error = int(error_code)
        self._warn = 0
        self._tcp_offset = tuple(tcp_offset) if tcp_offset is not None else tcp_offset_mm()
        self._pose = [float(v) for v in (start_pose if start_pose is not None else calibration.poses["home"])]
        self._q = pose_q("home")
        pos, yaw = pose_target(self._pose)
        self._q, _ = solve_pose(pos / 1000.0, yaw, q0=self._q)
        self._gripper_enabled = False
        self._gripper_pos = float(calibration.gripper.open)
        self._gripper_speed = float(calibration.gripper.speed)
        self._last_speed, self._last_acc = 100.0, 2000.0
        self._faults = faults
        self._counts: dict[str, int] = {}

    # -- properties (no call recorded, as the SDK's are reads of reported state) ----------------
    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def error_code(self) -> int:
        return self._error

    @property
    def warn_code(self) -> int:
        return self._warn

    @property
    def has_error(self) -> bool:
        return self._error != 0

    @property
    def has_warn(self) -> bool:
        return self._warn != 0

    @property
    def has_err_warn(self) -> bool:
        return self.has_error or self.has_warn

    @property
    def state(self) -> int:
        return self._state

    @property
    def mode(self) -> int:
        return self._mode

    @property
    def default_is_radian(self) -> bool:
        return self._default_is_radian

    @property
    def position(self) -> list[float]:
        return self._angles_out(self._pose, None)

    @property
    def angles(self) -> list[float]:
        return [v if self._default_is_radian else math.degrees(v) for v in self._q]

    @property
    def tcp_offset(self) -> list[float]:
        return list(self._tcp_offset)

    # -- bookkeeping -------------------------------------------------------------------------------
    def _enter(self, method: str, args: dict[str, Any]) -> int | None:
        """Count and record a call; apply an injected fault. Returns a code to return at once, or None."""
        n = self._counts[method] = self._counts.get(method, 0) + 1
        self.calls.append({"method": method, "args": args, "code": None})
        if self._faults["raise"] == (method, n):
            self._connected = False
            self.calls[-1]["code"] = "raised"
            raise ConnectionResetError(f"fake xArm: connection reset during {method} #{n}")
        if self._faults["drop"] == (method, n):
            self._connected = False
        if not self._connected:
            return NOT_CONNECTED
        if self._faults["fail"] == (method, n):
            self._error, self._state = COLLISION_ERROR, STATE_STOPPED
            return HAS_ERROR
        return None

    def _done(self, code: int) -> int:
        self.calls[-1]["code"] = code
        return code

    def _violate(self, kind: str, error: int, message: str) -> int:
        self.violations.append({"call": len(self.calls), "kind": kind, "message": message})
        self._error, self._state = error, STATE_STOPPED
        return self._done(HAS_ERROR)

    def _angles_out(self, pose: Sequence[float], is_radian: bool | None) -> list[float]:
        rad = self._default_is_radian if is_radian is None else is_radian
        return [float(v) for v in pose[:3]] + [math.radians(v) if rad else float(v) for v in pose[3:]]

    def _ready(self) -> int | None:
        if self._error:
            return HAS_ERROR
        if not self._enabled or self._state != STATE_READY:
            return NOT_READY
        return None

    # -- connection and state ----------------------------------------------------------------------
    def connect(self, port: str | None = None, baudrate=None, timeout=None, axis=None, **kwargs) -> None:
        self._enter("connect", {"port": port})
        self._connected = True
        self._done(OK)

    def disconnect(self) -> None:
        self._enter("disconnect", {})
        self._connected = False
        self._done(OK)

    def motion_enable(self, enable: bool = True, servo_id: int | None = None) -> int:
        early = self._enter("motion_enable", {"enable": enable, "servo_id": servo_id})
        if early is not None:
            return self._done(early)
        self._enabled = bool(enable)
        return self._done(OK)

    def set_mode(self, mode: int = 0, detection_param: int = 0) -> int:
        early = self._enter("set_mode", {"mode": mode})
        if early is not None:
            return self._done(early)
        self._mode = int(mode)
        return self._done(OK)

    def set_state(self, state: int = 0) -> int:
        early = self._enter("set_state", {"state": state})
        if early is not None:
            return self._done(early)
        # the controller stays stopped while it holds an error (the SDK still answers 0: not a motion)
        self._state = int(state) if not self._error else STATE_STOPPED
        return self._done(OK)

    def clean_error(self) -> int:
        early = self._enter("clean_error", {})
        if early is not None:
            return self._done(early)
        self._error = 0
        return self._done(OK)

    def clean_warn(self) -> int:
        early = self._enter("clean_warn", {})
        if early is not None:
            return self._done(early)
        self._warn = 0
        return self._done(OK)

    def get_err_warn_code(self, show: bool = False, lang: str = "en") -> tuple[int, list[int]]:
        early = self._enter("get_err_warn_code", {})
        code = early if early is not None else OK
        self._done(code)
        return code, [self._error, self._warn]

    def emergency_stop(self) -> None:
        self._enter("emergency_stop", {})
        self._state = STATE_STOPPED
        self.calls[-1]["code"] = None

    # -- reading -----------------------------------------------------------------------------------
    def get_position(self, is_radian: bool | None = None) -> tuple[int, list[float]]:
        early = self._enter("get_position", {"is_radian": is_radian})
        if early is not None:
            self._done(early)
            return early, []
        self._done(OK)
        return OK, self._angles_out(self._pose, is_radian)

    def get_servo_angle(self, servo_id: int | None = None, is_radian: bool | None = None,
                        is_real: bool = False) -> tuple[int, list[float]]:
        early = self._enter("get_servo_angle", {"servo_id": servo_id, "is_radian": is_radian})
        if early is not None:
            self._done(early)
            return early, []
        rad = self._default_is_radian if is_radian is None else is_radian
        self._done(OK)
        return OK, [float(v) if rad else math.degrees(v) for v in self._q]

    def get_gripper_position(self, **kwargs) -> tuple[int, float | None]:
        early = self._enter("get_gripper_position", {})
        if early is not None:
            self._done(early)
            return early, None
        self._done(OK)
        return OK, self._gripper_pos

    # -- motion ------------------------------------------------------------------------------------
    def set_position(self, x=None, y=None, z=None, roll=None, pitch=None, yaw=None, radius=None, speed=None,
                     mvacc=None, mvtime=None, relative=False, is_radian=None, wait=False, timeout=None,
                     **kwargs) -> int:
        args = {"x": x, "y": y, "z": z, "roll": roll, "pitch": pitch, "yaw": yaw, "speed": speed, "mvacc": mvacc,
                "relative": relative, "is_radian": is_radian, "wait": wait}
        early = self._enter("set_position", args)
        if early is not None:
            return self._done(early)
        rad = self._default_is_radian if is_radian is None else is_radian
        given = [x, y, z, roll, pitch, yaw]
        base = [0.0] * 6 if relative else self._pose
        target = []
        for i, v in enumerate(given):
            if v is None:  # the SDK keeps the last value of an axis left out
                target.append(self._pose[i])
                continue
            v = float(v) if i < 3 or not rad else math.degrees(float(v))
            target.append(base[i] + v if relative else v)
        if any(not ANGLE_RANGE[0] - 1e-6 <= a <= ANGLE_RANGE[1] + 1e-6 for a in target[3:]):
            return self._done(OUT_OF_RANGE)
        not_ready = self._ready()
        if not_ready is not None:
            return self._done(not_ready)
        cal = self.calibration
        spd = self._last_speed if speed is None else float(speed)
        acc = self._last_acc if mvacc is None else float(mvacc)
        if not 0.0 < spd <= cal.motion.max_tcp_speed:
            return self._violate("tcp_speed", ERROR_SPEED, f"speed {spd:g} mm/s over {cal.motion.max_tcp_speed:g}")
        if not 0.0 < acc <= cal.motion.max_tcp_acc:
            return self._violate("tcp_acc", ERROR_SPEED, f"acceleration {acc:g} mm/s^2 over {cal.motion.max_tcp_acc:g}")
        lo, hi = np.asarray(cal.workspace.lower), np.asarray(cal.workspace.upper)
        xyz = np.asarray(target[:3])
        if np.any(xyz < lo - 1e-6) or np.any(xyz > hi + 1e-6):
            return self._violate("workspace", ERROR_BOUNDARY, f"target {xyz.round(1).tolist()} mm outside the box "
                                                              f"{lo.tolist()} .. {hi.tolist()}")
        if tool_down_error(target) > _DOWN_TOL_DEG:
            return self._violate("orientation", ERROR_JOINT_LIMIT, f"tool not pointing down: {target[3:]}")
        pos, heading = pose_target(target)
        q, err = self._solve(pos / 1000.0, heading, q0=self._q)
        beyond = (q < self._arm.lower - 1e-6) | (q > self._arm.upper + 1e-6)
        if err > _REACH_TOL_M or beyond.any():
            return self._violate("joint_limits", ERROR_JOINT_LIMIT,
                                 f"no joint angles within the ranges reach {xyz.round(1).tolist()} mm "
                                 f"(IK error {err * 1000:.1f} mm)")
        self._pose, self._q = target, q
        self._last_speed, self._last_acc = spd, acc
        return self._done(OK)

    def set_gripper_mode(self, mode: int, **kwargs) -> int:
        early = self._enter("set_gripper_mode", {"mode": mode})
        return self._done(early if early is not None else OK)

    def set_gripper_enable(self, enable: bool, **kwargs) -> int:
        early = self._enter("set_gripper_enable", {"enable": enable})
        if early is not None:
            return self._done(early)
        self._gripper_enabled = bool(enable)
        return self._done(OK)

    def set_gripper_speed(self, speed: float, **kwargs) -> int:
        early = self._enter("set_gripper_speed", {"speed": speed})
        if early is not None:
            return self._done(early)
        self._gripper_speed = float(speed)
        return self._done(OK)

    def set_gripper_position(self, pos: float, wait: bool = False, speed: float | None = None,
                             auto_enable: bool = False, timeout: float | None = None, **kwargs) -> int:
        early = self._enter("set_gripper_position", {"pos": pos, "wait": wait, "speed": speed})
        if early is not None:
            return self._done(early)
        # The gripper is its own device: the SDK sends it positions whatever the arm's state or error.
        if auto_enable:
            self._gripper_enabled = True
        lo, hi = self.calibration.gripper.pulse_range
        if not lo <= float(pos) <= hi:
            return self._violate("gripper", ERROR_BOUNDARY, f"gripper position {pos} outside {lo:g} .. {hi:g}")
        self._gripper_pos = float(pos)
        if speed is not None:
            self._gripper_speed = float(speed)
        return self._done(OK)

    # -- reading the record --------------------------------------------------------------------------
    def motions(self) -> list[dict[str, Any]]:
        """The ``set_position`` and ``set_gripper_position`` calls that succeeded, in order."""
        return [c for c in self.calls if c["method"] in ("set_position", "set_gripper_position") and c["code"] == OK]
