"""The scripted expert as a labeler of the states another policy visits."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from navir_env.api import EELimits

from ..reactive import ReactiveExpert

__all__ = ["ExpertLabeler"]


class ExpertLabeler:
    """The expert as a labeler of states a (possibly different) policy visits.

    ``label(obs)`` is :class:`~agents.reactive.ReactiveExpert`'s action for ``obs``: the
    scripted expert's plans decided afresh from each observation (the controller's targets
    and every object's accumulated turn are in it, :mod:`navir_env.obs`), so whoever acted
    before, each label is a function of what the policy sees.
    """

    def __init__(self, limits: EELimits = EELimits()):
        self.expert = ReactiveExpert(limits=limits)

    def reset(self) -> None:
        """Start a new episode."""
        self.expert.reset()

    def label(self, obs: Mapping[str, Any]) -> np.ndarray:
        """The expert's action (5,) float32 for ``obs``."""
        return np.asarray(self.expert.act(obs), np.float32)
