"""The ``policy.json`` card of a trained policy (sb3 runs here; :mod:`agents.bc` writes the same format)."""

from __future__ import annotations

import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from navir_avsr.runtime.versions import versions

from ..policy_io import FOCUS_FIELDS, HEADING_HARMONICS, OBS_LAYOUT
from ..seeds import EVAL_SEED0
from .config import TrainSettings

__all__ = ["ORACLE_NOTE", "CARD_VERSIONS", "card_versions", "observation_entry", "card"]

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


def card(settings: TrainSettings, timesteps: int, state: dict, final: dict, results: list[dict], timing: dict,
          recognizer_name: str, command: str | None, eval_snr_db, eval_speakers: str, noise: str,
          verbs: Sequence[str], out: Path) -> dict:
    """The ``policy.json`` card of a finished SB3 run (format ``navir-sb3-policy``, version 1).

    Args:
        timesteps: the model's total env steps; ``state``: the run's ``run.json``.
        final: the held-out evaluation of the final weights; ``results``: every held-out evaluation.
        timing: :func:`agents.timing.time_shares` of the last (resumed) run.
        recognizer_name: :func:`agents.factory.recognizer_name` of what decoded the commands.
        command: the command line (default ``sys.argv``).
    """
    snr = "clean" if eval_snr_db is None else eval_snr_db
    eval_cmd = (f"navir eval --policy sb3:{out / 'policy.zip'} --modality {settings.modality} --snr-db {snr} "
                f"--noise {noise} --speakers {eval_speakers} --verbs {','.join(verbs)} "
                f"--episodes {final['episodes']} --seed {EVAL_SEED0}")
    return {
        "format": "navir-sb3-policy", "format_version": 1,
        "algo": settings.algo, "verbs": list(settings.verbs), "modality": settings.modality,
        "recognizer": recognizer_name, "note": ORACLE_NOTE if settings.modality == "oracle" else None,
        "command": command if command is not None else shlex.join(sys.argv),
        "timesteps": timesteps,
        "wall_s_total": round(sum(r["wall_s"] for r in state["runs"]), 3),
        "runs": [{k: r[k] for k in ("from_timesteps", "to_timesteps", "wall_s", "interrupted")} for r in state["runs"]],
        "success": {**final, "condition": {"snr_db": eval_snr_db, "noise": noise, "speakers": eval_speakers,
                                           "modality": settings.modality},
                    "best_during_training": max((r["success_rate"] for r in results), default=None),
                    "equivalent_eval_command": eval_cmd},
        "decode_timing_last_run": timing,
        "training_env": {k: v for k, v in settings.to_json().items() if k not in ("algo", "hyperparameters")},
        "hyperparameters": settings.hyperparameters,
        "observation": observation_entry(),
        "versions": card_versions(),
        "created_unix": round(time.time(), 3),
    }
