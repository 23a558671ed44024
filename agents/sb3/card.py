"""The ``policy.json`` card of a trained policy (sb3 runs here; :mod:`agents.bc` writes the same format)."""

from __future__ import annotations

import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from ..runs import ORACLE_NOTE, card_versions, observation_entry
from ..seeds import EVAL_SEED0
from .config import TrainSettings

__all__ = ["card"]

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
