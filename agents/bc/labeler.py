"""The scripted expert as a labeler of the states another policy visits."""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from navir_env.robot import EELimits

from ..scripted import ScriptedExpert, View

__all__ = ["ExpertLabeler"]


class ExpertLabeler:
    """The scripted expert as a labeler of states a (possibly different) policy visits.

    ``label(obs)`` is the expert's action for ``obs``. Before each label the expert's model
    of the controller's TCP target is set to the measured TCP (clipped to the workspace,
    as the controller's own reset does), so the position part of every label is a function
    of the observation alone: ``clip((waypoint - tcp) / step)``, never of a target the
    policy cannot see. (This expert still succeeds on every goto and pick episode tried.)
    The yaw target stays integrated; call ``executed(obs, a)`` with the action actually sent
    to the env so it follows what the controller really did.
    """

    def __init__(self, limits: EELimits = EELimits()):
        self.expert = ScriptedExpert(limits=limits)
        self.limits = limits

    def reset(self) -> None:
        self.expert.reset()

    def label(self, obs: Mapping[str, Any]) -> np.ndarray:
        ex, m = self.expert, self.expert._model
        if not ex._fresh:  # the first act() syncs the whole model itself
            m.pos = np.clip(View.from_obs(obs).tcp, m.lower, m.upper)
        self._before = (m.pos.copy(), float(m.yaw))
        return np.asarray(ex.act(obs), np.float32)

    def executed(self, obs: Mapping[str, Any], action: np.ndarray) -> None:
        """Re-integrate the expert's controller-target model with the executed ``action`` (as ``EEController``)."""
        m, lim = self.expert._model, self.limits
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        pos, yaw = self._before
        tcp = View.from_obs(obs).tcp
        target = np.clip(pos + a[:3] * lim.step_pos, tcp - lim.lead, tcp + lim.lead)
        m.pos = np.clip(target, m.lower, m.upper)
        m.yaw = float(np.clip(yaw + a[3] * lim.step_yaw, -math.pi, math.pi))
