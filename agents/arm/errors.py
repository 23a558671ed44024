"""The base of :mod:`agents.arm`'s errors.

Each concrete error also derives from the builtin it behaves as: a
:class:`~agents.arm.calibration.CalibrationError` or an
:class:`~agents.arm.safety.UnsafePlanError` is a ``ValueError`` (the input is wrong), a
:class:`~agents.arm.plan.PlanError` or an :class:`~agents.arm.xarm.ArmFault` a
``RuntimeError`` (something went wrong while working).
"""

from agents.errors import AgentsError

__all__ = ["ArmError"]


class ArmError(AgentsError):
    """Base of every error of :mod:`agents.arm` (never raised itself)."""
