"""The scripted expert as a labeler of the states another policy visits."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from navir_env.robot import EELimits

from ..scripted import ScriptedExpert

__all__ = ["ExpertLabeler"]


class ExpertLabeler:
    """The scripted expert as a labeler of states a (possibly different) policy visits.

    ``label(obs)`` is the expert's action for ``obs``. The expert reads the controller's
    TCP target and every object's accumulated turn from the observation
    (:mod:`navir_env.obs`), so whoever acted before, each label is the expert's answer to
    what the policy sees, given how far the expert's plan has got along the visited states.
    """

    def __init__(self, limits: EELimits = EELimits()):
        self.expert = ScriptedExpert(limits=limits)

    def reset(self) -> None:
        """Start a new episode."""
        self.expert.reset()

    def label(self, obs: Mapping[str, Any]) -> np.ndarray:
        """The expert's action (5,) float32 for ``obs``."""
        return np.asarray(self.expert.act(obs), np.float32)
