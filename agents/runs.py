"""What BC and SB3 policy-training runs share: their cards' common entries, the modalities a policy
trains on, the training env's keywords, the JSON-lines run log, and what a run's settings give.

Both :mod:`agents.bc` and :mod:`agents.sb3` import this module and neither imports the other.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from navir_avsr.lang.grammar import Command
from navir_avsr.runtime.versions import versions

from .factory import MODEL_MODALITIES, ORACLE
from .policy_io import FOCUS_FIELDS, HEADING_HARMONICS, OBS_LAYOUT

__all__ = ["RunSettings", "TRAIN_MODALITIES", "ORACLE_NOTE", "CARD_VERSIONS", "card_versions", "observation_entry",
           "training_env_kwargs", "JsonlLog"]


class RunSettings(Protocol):
    """A run's settings as its checkpoints and ``run.json`` record them (``BCSettings``, ``TrainSettings``)."""

    def to_json(self) -> dict: ...


#: The modalities a policy trains on (:data:`agents.factory.MODALITIES`, in the order this module's messages list them).
TRAIN_MODALITIES: tuple[str, ...] = (*MODEL_MODALITIES, ORACLE)

ORACLE_NOTE = ("oracle: trained and evaluated on the TRUE command (a control-side reference); "
               "not a policy that hears the operator")
#: The ``versions`` a policy card records, in order (:func:`navir_avsr.training.evaluate.versions`).
CARD_VERSIONS: tuple[str, ...] = ("navir", "stable_baselines3", "torch", "mujoco", "gymnasium", "numpy", "python")


def card_versions() -> dict[str, str]:
    """The card's ``versions``: :data:`CARD_VERSIONS` of this process."""
    return versions(*CARD_VERSIONS)


def observation_entry() -> dict:
    """The card's ``observation``: the policy input's layout and the action's meaning."""
    return {"layout": [[k, list(s)] for k, s in OBS_LAYOUT] + [["focus", [sum(n for _, n in FOCUS_FIELDS)]]],
            "focus": [[k, n] for k, n in FOCUS_FIELDS], "heading_harmonics": list(HEADING_HARMONICS),
            "action": "ee (dx, dy, dz, dyaw, gripper)"}



def training_env_kwargs(verbs: Sequence[str], snr_db, noise: str, speakers: str, reward_type: str,
                        max_episode_steps: int | None, env_kwargs: Mapping[str, Any] | None) -> dict:
    """The ``gym.make("NavirCell-v0", ...)`` arguments of a policy-training condition (sb3 and bc).

    End-effector control, the given verbs, noise, speakers and reward; ``env_kwargs`` is
    added as is and ``max_episode_steps`` (when set) overrides the registered time limit.
    """
    kw = {"snr_db": snr_db, "noise": noise, "speakers": speakers, "reward_type": reward_type,
          "verbs": tuple(verbs), "control": "ee", **dict(env_kwargs or {})}
    if max_episode_steps is not None:
        kw["max_episode_steps"] = int(max_episode_steps)
    return kw



class JsonlLog:
    """Append-only JSON-lines log: one object per event, flushed at once (a crash loses nothing written)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, event: str, **fields: Any) -> dict:
        rec = {"event": event, "unix": round(time.time(), 3), **fields}
        with self.path.open("a", encoding="utf-8") as f:
            f.write(json.dumps(rec, default=_plain) + "\n")
        return rec


def _plain(x: Any) -> Any:
    if isinstance(x, Command):
        return x.to_dict()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


