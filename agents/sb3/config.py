"""What defines an SB3 training run, its default hyperparameters, and every check made before work starts."""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navir_avsr.lang.grammar import check_verbs

from ..factory import check_modality
from ..policy_io import ALGOS
from ..runs import TRAIN_MODALITIES
from ..seeds import training_seed
from .run_folder import latest_checkpoint

__all__ = ["DEFAULT_SNR_DB", "MUST_MATCH", "TrainSettings", "default_hyperparameters",
           "check_resumable", "check_run"]

DEFAULT_SNR_DB = (-15.0, 0.0)


def default_hyperparameters(algo: str, n_envs: int) -> dict[str, Any]:
    """The SB3 keyword arguments ``train`` uses unless ``algo_kwargs`` overrides them.

    SAC: one gradient step per collected transition (``gradient_steps=-1``, whatever
    ``n_envs``), gamma 0.97 (episodes are at most 300 control steps and success ends
    them). PPO: 256 steps per env per rollout.
    """
    if algo == "sac":
        return {"learning_rate": 3e-4, "buffer_size": 300_000, "learning_starts": 1_000, "batch_size": 256,
                "tau": 0.005, "gamma": 0.97, "train_freq": 1, "gradient_steps": -1,
                "policy_kwargs": {"net_arch": [256, 256]}}
    if algo == "ppo":
        n_steps = 256
        return {"learning_rate": 3e-4, "n_steps": n_steps, "batch_size": 64 if n_steps * n_envs >= 64 else n_steps,
                "n_epochs": 10, "gamma": 0.97, "gae_lambda": 0.95, "ent_coef": 0.0,
                "policy_kwargs": {"net_arch": [256, 256]}}
    raise ValueError(f"unknown algo {algo!r}; expected one of {ALGOS}")


@dataclass
class TrainSettings:
    """What defines a run; stored in ``run.json`` and checked again on resume."""

    algo: str
    verbs: tuple[str, ...]
    modality: str
    snr_db: Any
    noise: str
    speakers: str
    reward_type: str
    seed: int
    n_envs: int
    max_episode_steps: int | None
    hyperparameters: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["verbs"] = list(self.verbs)
        d["snr_db"] = list(self.snr_db) if isinstance(self.snr_db, (tuple, list)) else self.snr_db
        return d


#: The settings a resumed run must share with the run it continues.
MUST_MATCH = ("algo", "verbs", "modality", "reward_type", "max_episode_steps")


def check_resumable(out: Path, settings: TrainSettings, resume: bool) -> dict | None:
    """The stored ``run.json`` of the run ``resume`` continues (None for a fresh run).

    Raises:
        ValueError: a fresh run in an occupied folder, nothing to resume, or a resume with
            other :data:`MUST_MATCH` settings.
    """
    run_file = out / "run.json"
    ckpt = latest_checkpoint(out)
    if not resume:
        if ckpt is not None or run_file.is_file():
            raise ValueError(f"{out} already holds a training run; pass resume=True (--resume) to continue it, "
                             f"or choose another output folder")
        return None
    if ckpt is None or not run_file.is_file():
        raise ValueError(f"nothing to resume in {out}: no run.json and checkpoints/ckpt_*_steps.zip")
    state = json.loads(run_file.read_text(encoding="utf-8"))
    old, new = state["settings"], settings.to_json()
    diff = {k: (old.get(k), new[k]) for k in MUST_MATCH if old.get(k) != new[k]}
    if diff:
        raise ValueError(f"cannot resume {out} with other settings: " +
                         ", ".join(f"{k} was {a!r}, now {b!r}" for k, (a, b) in diff.items()))
    return state


def check_run(algo: str, verbs: Sequence[str], timesteps: int, envs: int, out_dir: str | os.PathLike, *,
              modality: str = "av", resume: bool = False, eval_freq: int = 10_000, eval_episodes: int = 20,
              checkpoint_freq: int = 20_000, log_freq: int = 2_000, snr_db=DEFAULT_SNR_DB, noise: str = "machinery",
              speakers: str = "seen", reward_type: str = "dense", seed: int = 0,
              algo_kwargs: Mapping[str, Any] | None = None,
              max_episode_steps: int | None = None) -> tuple[TrainSettings, dict | None]:
    """Every check :func:`agents.sb3.train` makes of its arguments and run folder, without doing any work.

    Returns:
        ``(settings, state)``: the run's settings and, when resuming, the stored ``run.json``.

    Raises:
        ValueError: see :func:`agents.sb3.train`.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; expected one of {ALGOS}")
    check_modality(modality, TRAIN_MODALITIES)
    check_verbs(verbs)
    for name, value, low in (("timesteps", timesteps, 1), ("envs", envs, 1), ("eval_freq", eval_freq, 0),
                             ("eval_episodes", eval_episodes, 1), ("checkpoint_freq", checkpoint_freq, 1),
                             ("log_freq", log_freq, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    training_seed(seed)  # a seed >= 0
    if reward_type not in ("dense", "sparse"):
        raise ValueError(f"unknown reward_type {reward_type!r}; expected 'dense' or 'sparse'")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} is a file; the output of a training run is a folder")
    hyper = {**default_hyperparameters(algo, envs), **dict(algo_kwargs or {})}
    settings = TrainSettings(algo, tuple(verbs), modality, snr_db, noise, speakers, reward_type, int(seed), envs,
                             max_episode_steps, json.loads(json.dumps(hyper, default=str)))
    return settings, check_resumable(out, settings, resume)
