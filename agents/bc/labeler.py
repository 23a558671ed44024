"""The scripted expert as a labeler of the states another policy visits."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from navir_env.robot import EELimits, integrate_target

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
        ex = self.expert
        if ex.synced:  # the first act() syncs the whole model itself
            ex.set_target(View.from_obs(obs).tcp)
        self._before = ex.target
        return np.asarray(ex.act(obs), np.float32)

    def executed(self, obs: Mapping[str, Any], action: np.ndarray) -> None:
        """Re-integrate the expert's controller-target model with the executed ``action`` (as ``EEController``)."""
        pos, yaw = self._before
        self.expert.set_target(*integrate_target(pos, yaw, action, View.from_obs(obs).tcp, self.limits))
