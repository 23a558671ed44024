"""``XArmDriver``: carry checked plans out on a uFactory xArm 6 through ``xarm-python-sdk``.

A thin layer over ``xarm.wrapper.XArmAPI`` (or anything with its methods, such as
:class:`~agents.arm.fake.FakeXArm`). The SDK is imported only when a real arm is
opened (:meth:`XArmDriver.open`); it is the optional extra ``xarm``
(``pip install 'navir[xarm]'``).

Opening an arm (:meth:`XArmDriver.prepare`): the connection must be up and the
controller free of errors; then ``motion_enable(True)``, ``set_mode(0)`` (position
control), ``set_state(0)``; the arm's ``tcp_offset`` must be the cell's TCP
(:func:`~agents.arm.sdk.tcp_offset_mm`; otherwise every target would put the
flange where the fingertips belong); the gripper is put in position mode and
enabled at the calibrated speed.

Carrying a plan out (:meth:`XArmDriver.execute`): the plan is checked again
(:func:`~agents.arm.safety.require_safe`: a refused plan sends nothing); the arm's
present TCP must lie in the workspace box (the first move starts there); then each
step is sent and waited for (``set_position(..., wait=True)`` in mm and degrees at
the step's speed and acceleration, ``set_gripper_position(pulse, wait=True)``),
after checking the connection is up and the controller holds no error. Any return
code but 0, any exception from the SDK, a lost connection, Ctrl-C or SIGTERM
stops the arm with ``emergency_stop()`` and raises :class:`ArmFault` saying why and
at which step (SIGTERM's :class:`SystemExit` is re-raised once the arm is stopped).

Every SDK call (method, arguments, return) goes to ``log``, when one is given.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from .calibration import Calibration
from .errors import ArmError
from .plan import Grip, MotionPlan, Move
from .safety import move_seconds, require_safe
from .sdk import OK, describe_code, tcp_offset_mm

__all__ = ["ArmFault", "XArmDriver", "INSTALL_HINT", "TCP_OFFSET_TOL"]

INSTALL_HINT = "the xArm SDK is not installed: pip install 'navir[xarm]' (xarm-python-sdk)"
#: How far (mm, deg) the arm's TCP offset may be from the cell's.
TCP_OFFSET_TOL = 1.0
# seconds added to a motion's estimated time before waiting for it counts as a fault
_WAIT_MARGIN_S = 10.0

Log = Callable[[dict[str, Any]], None]


class ArmFault(ArmError, RuntimeError):
    """The arm could not be used or was stopped: an SDK error code, an exception, a lost connection.

    Attributes:
        reason: what happened.
        stopped: whether ``emergency_stop()`` was sent (False when nothing had moved yet).
        step: the plan step it happened at, or None.
    """

    def __init__(self, reason: str, *, stopped: bool, step: int | None = None):
        self.reason, self.stopped, self.step = reason, stopped, step
        super().__init__(reason)


class XArmDriver:
    """An opened arm (see the module docstring).

    Args:
        api: an ``XArmAPI`` (``is_radian=False``) or a :class:`~agents.arm.fake.FakeXArm`, connected.
        calibration: the cell (speeds are the plans', limits the calibration's).
        log: called with one dict per SDK call.
    """

    def __init__(self, api: Any, calibration: Calibration, *, log: Log | None = None):
        self.api = api
        self.calibration = calibration
        self._log = log
        self.sent = 0

    @classmethod
    def open(cls, host: str, calibration: Calibration, *, log: Log | None = None,
             api_factory: Callable[..., Any] | None = None) -> XArmDriver:
        """Connect to the arm at ``host`` and :meth:`prepare` it.

        Args:
            api_factory: ``XArmAPI`` itself by default (imported here).

        Raises:
            ArmFault: the SDK is missing (:data:`INSTALL_HINT`), the arm cannot be reached, or
                :meth:`prepare` refuses it.
        """
        if api_factory is None:
            try:
                from xarm.wrapper import XArmAPI  # type: ignore[import-not-found]
            except ImportError:
                raise ArmFault(INSTALL_HINT, stopped=False) from None
            api_factory = XArmAPI
        try:
            api = api_factory(host, is_radian=False)
        except Exception as exc:  # the SDK raises bare Exceptions when the socket cannot be opened
            raise ArmFault(f"cannot connect to the xArm at {host}: {exc}", stopped=False) from None
        driver = cls(api, calibration, log=log)
        try:
            driver.prepare()
        except BaseException:
            driver.close()
            raise
        return driver

    # -- calls -----------------------------------------------------------------------------------
    def _call(self, method: str, *args: Any, **kwargs: Any) -> Any:
        try:
            out = getattr(self.api, method)(*args, **kwargs)
        except Exception as exc:
            self._record(method, args, kwargs, f"raised {type(exc).__name__}: {exc}")
            raise
        self._record(method, args, kwargs, out)
        return out

    def _record(self, method: str, args: tuple, kwargs: dict, out: Any) -> None:
        if self._log is not None:
            self._log({"t": round(time.time(), 3), "call": method, "args": list(args), "kwargs": kwargs,
                       "returned": out if isinstance(out, (int, float, str, type(None))) else repr(out)})

    def _code(self, method: str, *args: Any, step: int | None = None, stop: bool, **kwargs: Any) -> Any:
        """Call a ``set_*`` (int code) or ``get_*`` ((code, value)) method; a code but 0 is a fault."""
        out = self._call(method, *args, **kwargs)
        code = out[0] if isinstance(out, tuple) else out
        if code != OK:
            where = f"step {step}: " if step is not None else ""
            self._fault(f"{where}{method} returned {describe_code(code, self._error_code())}", stop=stop, step=step)
        return out

    def _error_code(self) -> int | None:
        try:
            return int(self.api.error_code)
        except Exception:  # a broken connection may not even report its error
            return None

    def _fault(self, reason: str, *, stop: bool, step: int | None = None) -> None:
        if stop:
            reason += self._emergency_stop()
        raise ArmFault(reason, stopped=stop, step=step)

    def _emergency_stop(self) -> str:
        """Send ``emergency_stop()``; what to add to the fault's reason."""
        try:
            self._call("emergency_stop")
        except Exception as exc:
            return f"; emergency_stop() failed too ({type(exc).__name__}: {exc}): use the arm's stop button"
        if not getattr(self.api, "connected", False):
            return ("; emergency_stop() sent, but the connection is down: the controller cannot hear it and may "
                    "finish its current move, so use the arm's stop button if it still moves")
        return "; emergency_stop() sent"

    def _live(self, step: int | None, *, stop: bool) -> None:
        if not self.api.connected:
            self._fault(f"{'step ' + str(step) + ': ' if step is not None else ''}the connection to the arm is lost",
                        stop=stop, step=step)
        err = self._error_code()
        if err:
            self._fault(f"{'step ' + str(step) + ': ' if step is not None else ''}the controller reports "
                        f"{describe_code(1, err)}", stop=stop, step=step)

    # -- opening -----------------------------------------------------------------------------------
    def prepare(self) -> None:
        """Make the arm ready to move (module docstring); nothing moves.

        Raises:
            ArmFault: not connected, a controller error, a setup call failing, or a TCP offset that is not
                the cell's.
        """
        self._live(None, stop=False)
        try:
            for method, kwargs in (("motion_enable", {"enable": True}), ("set_mode", {"mode": 0}),
                                   ("set_state", {"state": 0})):
                self._code(method, stop=True, **kwargs)
            self._live(None, stop=True)
            offset = [float(v) for v in self.api.tcp_offset]
            want = tcp_offset_mm()
            if np.max(np.abs(np.subtract(offset, want))) > TCP_OFFSET_TOL:
                self._fault(f"the arm's TCP offset is {offset} (mm, deg); navir's plans need the cell's TCP "
                            f"{[round(v, 3) for v in want]}: set it with set_tcp_offset or in xArm Studio",
                            stop=True)
            self._code("set_gripper_mode", 0, stop=True)
            self._code("set_gripper_enable", True, stop=True)
            self._code("set_gripper_speed", self.calibration.gripper.speed, stop=True)
        except ArmFault:
            raise
        except Exception as exc:
            raise ArmFault(f"preparing the arm, the SDK raised {type(exc).__name__}: {exc}{self._emergency_stop()}",
                           stopped=True) from exc

    def position(self) -> list[float]:
        """The TCP pose the arm reports (base frame, mm and degrees)."""
        _, pose = self._code("get_position", is_radian=False, stop=True)
        return [float(v) for v in pose]

    # -- carrying a plan out -------------------------------------------------------------------------
    def execute(self, plan: MotionPlan) -> dict[str, Any]:
        """Send every step of ``plan`` (module docstring) and return what was done.

        Returns:
            ``{"steps_sent": n, "final_pose": [...]}``.

        Raises:
            UnsafePlanError: the plan breaks a limit (nothing is sent).
            ArmFault: the arm is not where a plan may start, or was stopped (the reason says why).
        """
        require_safe(plan, self.calibration)
        step: int | None = None
        try:
            self._live(None, stop=False)
            here = self.position()
            outside = self.calibration.workspace.outside(here[:3])
            if outside:
                self._fault(f"the arm's TCP is at ({here[0]:.1f}, {here[1]:.1f}, {here[2]:.1f}) mm, outside the "
                            f"workspace box ({outside}); jog it inside before a plan starts", stop=False)
            previous = here
            for step, s in enumerate(plan.steps):
                self._live(step, stop=True)
                if isinstance(s, Move):
                    x, y, z, roll, pitch, yaw = s.pose
                    distance = float(np.linalg.norm(np.subtract(s.pose[:3], previous[:3])))
                    timeout = move_seconds(distance, s.speed, s.acc) * 2.0 + _WAIT_MARGIN_S
                    self._code("set_position", step=step, stop=True, x=x, y=y, z=z, roll=roll, pitch=pitch, yaw=yaw,
                               speed=s.speed, mvacc=s.acc, is_radian=False, wait=True, timeout=timeout)
                    previous = list(s.pose)
                elif isinstance(s, Grip):
                    self._code("set_gripper_position", s.pulse, step=step, stop=True, wait=True, speed=s.speed,
                               timeout=_WAIT_MARGIN_S)
                self.sent += 1
            self._live(None, stop=True)
            return {"steps_sent": len(plan.steps), "final_pose": [round(v, 3) for v in self.position()]}
        except ArmFault:
            raise
        except KeyboardInterrupt:
            where = f"at step {step}" if step is not None else "before the first step"
            raise ArmFault(f"interrupted (Ctrl-C) {where}{self._emergency_stop()}", stopped=True,
                           step=step) from None
        except Exception as exc:
            where = f"step {step}" if step is not None else "before the first step"
            raise ArmFault(f"{where}: the SDK raised {type(exc).__name__}: {exc}{self._emergency_stop()}",
                           stopped=True, step=step) from exc
        except BaseException:  # SIGTERM (SystemExit): stop the arm, then let the command end as it must
            self._emergency_stop()
            raise

    def close(self) -> None:
        """Disconnect (the arm keeps its state); errors while disconnecting are ignored."""
        try:
            self._call("disconnect")
        except Exception:  # already gone
            pass

    def __enter__(self) -> XArmDriver:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False
