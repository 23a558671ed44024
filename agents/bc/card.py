"""The ``policy.json`` card of a behaviour-cloning run (the format of :mod:`agents.sb3.card`, whose shared
entries are :mod:`agents.runs`')."""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path

from ..runs import ORACLE_NOTE, observation_entry
from ..seeds import EVAL_SEED0
from .fit import QF_ARCH
from .settings import SEED_STRIDE, BCSettings, episode_seed0

__all__ = ["card"]


def card(settings: BCSettings, iterations: list[dict], wall: float, collect_s: float, fit_s: float,
          final: dict | None, recognizer_name: str, command: str | None, eval_snr_db, eval_speakers: str, out: Path,
          versions: dict, model) -> dict:
    """The ``policy.json`` card of a BC run, in the sb3 card format (``algo: "bc"``, ``sb3_class: "SAC"``).

    Args:
        iterations: one row per iteration (the log's); ``wall``, ``collect_s``, ``fit_s``: seconds.
        final: the held-out evaluation (None when skipped).
        recognizer_name: :func:`agents.factory.recognizer_name` of what decoded the commands.
        command: the command line (default ``sys.argv``); ``versions``: :func:`agents.runs.card_versions`.
    """
    snr = "clean" if eval_snr_db is None else eval_snr_db
    n_eval = final["episodes"] if final else 100
    eval_cmd = (f"navir eval --policy sb3:{out / 'policy.zip'} --modality {settings.modality} --snr-db {snr} "
                f"--noise {settings.noise} --speakers {eval_speakers} --verbs {','.join(settings.verbs)} "
                f"--episodes {n_eval} --seed {EVAL_SEED0}")
    transitions = int(sum(r["transitions"] for r in iterations))
    return {
        "format": "navir-sb3-policy", "format_version": 1,
        "algo": "bc", "sb3_class": "SAC",
        "method": ("behaviour cloning of agents.scripted.ScriptedExpert acting on the decoded command "
                   f"(iteration 0: {settings.episodes} expert episodes, "
                   f"executed with N(0, {settings.action_noise}) action noise), "
                   f"then {settings.dagger_iters} DAgger "
                   f"iterations of {settings.dagger_episodes} learner episodes labelled by the expert; the SAC "
                   "actor's tanh(mu) fit by MSE; critics untrained"
                   + (f"; each goto sample also fit in {settings.augment} copies with another sample's objects, "
                      "relabelled by the expert, each pick sample with another sample's other objects"
                      if settings.augment else "")),
        "verbs": list(settings.verbs), "modality": settings.modality,
        "recognizer": recognizer_name, "note": ORACLE_NOTE if settings.modality == "oracle" else None,
        "command": command if command is not None else shlex.join(sys.argv),
        "timesteps": transitions,
        "wall_s_total": round(wall, 3),
        "wall_s_collect": round(collect_s, 3), "wall_s_fit": round(fit_s, 3),
        "iterations": iterations,
        "success": None if final is None else {
            **final, "condition": {"snr_db": eval_snr_db, "noise": settings.noise, "speakers": eval_speakers,
                                   "modality": settings.modality},
            "equivalent_eval_command": eval_cmd},
        "training_env": {k: v for k, v in settings.to_json().items()
                         if k in ("verbs", "modality", "snr_db", "noise", "speakers", "seed", "max_steps",
                                  "action_noise")}
        | {"episode_seeds": f"iteration k, episode i: {episode_seed0(settings.seed, 0)} + {SEED_STRIDE} k + i"},
        "hyperparameters": {k: v for k, v in settings.to_json().items()
                            if k in ("episodes", "dagger_iters", "dagger_episodes", "beta", "steps", "net_arch",
                                     "batch_size", "lr", "augment")}
        | {"qf_arch": list(QF_ARCH), "ignored_inputs": "robot[0:12] (joint angles, joint velocities)"},
        "observation": observation_entry(),
        "versions": versions,
        "created_unix": round(time.time(), 3),
    }
