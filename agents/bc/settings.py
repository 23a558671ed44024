"""What defines a behaviour-cloning run, its episode seeds, and every check made before work starts."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from navir_avsr.lang.grammar import check_verbs

from ..factory import check_modality
from ..runs import TRAIN_MODALITIES
from ..seeds import training_seed
from .checkpoint import check_same_settings, has_checkpoint

__all__ = ["SEED_STRIDE", "episode_seed0", "BCSettings", "check_bc"]

#: Training episode ``i`` of iteration ``it`` uses seed ``training_seed(seed) + SEED_STRIDE * it + i``
#: (:func:`episode_seed0`): from ``agents.seeds.TRAIN_SEED0`` up, disjoint from every evaluation seed.
SEED_STRIDE = 10_000


def episode_seed0(seed: int, iteration: int) -> int:
    """The seed of episode 0 of DAgger ``iteration`` (0 = the expert rollouts) in a run with ``seed``."""
    return training_seed(seed) + SEED_STRIDE * int(iteration)


@dataclass
class BCSettings:
    """What defines a BC run (see :func:`agents.bc.train_bc` for each field); stored in its log and card."""

    verbs: tuple[str, ...]
    modality: str
    snr_db: Any
    noise: str
    speakers: str
    seed: int
    episodes: int
    dagger_iters: int
    dagger_episodes: int
    beta: float
    steps: int
    net_arch: tuple[int, ...]
    batch_size: int
    lr: float
    max_steps: int | None
    action_noise: float = 0.0
    augment: int = 0

    def to_json(self) -> dict:
        d = asdict(self)
        d["verbs"], d["net_arch"] = list(self.verbs), list(self.net_arch)
        d["snr_db"] = list(self.snr_db) if isinstance(self.snr_db, (tuple, list)) else self.snr_db
        return d


def check_bc(verbs: Sequence[str], out_dir: str | os.PathLike, *, modality: str = "av", episodes: int = 200,
             dagger_iters: int = 4, dagger_episodes: int = 200, beta: float = 0.0, steps: int = 4000,
             net_arch: Sequence[int] = (256, 256), batch_size: int = 256, lr: float = 1e-3,
             eval_episodes: int = 100, snr_db=(-15.0, 0.0), noise: str = "machinery", speakers: str = "seen",
             seed: int = 0, max_steps: int | None = None, action_noise: float = 0.3, augment: int = 0,
             resume: bool = False) -> BCSettings:
    """Every check :func:`agents.bc.train_bc` makes before doing any work; returns the settings.

    Raises:
        ValueError: bad verbs, modality, counts, an occupied ``out_dir``, or ``resume`` without a cut run
            there (and a cut run there without ``resume``).
    """
    check_modality(modality, TRAIN_MODALITIES)
    check_verbs(verbs)
    for name, value, low in (("episodes", episodes, 1), ("dagger_iters", dagger_iters, 0),
                             ("dagger_episodes", dagger_episodes, 1), ("steps", steps, 1),
                             ("batch_size", batch_size, 1), ("eval_episodes", eval_episodes, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    training_seed(seed)  # a seed >= 0
    if max(episodes, dagger_episodes) >= SEED_STRIDE:
        raise ValueError(f"at most {SEED_STRIDE - 1} episodes per iteration")
    if not 0.0 <= float(beta) <= 1.0:
        raise ValueError(f"beta must be in [0, 1], got {beta!r}")
    if not net_arch or any(int(h) < 1 for h in net_arch):
        raise ValueError(f"net_arch must be positive layer widths, got {net_arch!r}")
    if isinstance(augment, bool) or not isinstance(augment, int) or not 0 <= augment <= 100:
        raise ValueError(f"augment must be an integer in [0, 100], got {augment!r}")
    if not 0.0 <= float(action_noise) <= 2.0:
        raise ValueError(f"action_noise must be in [0, 2], got {action_noise!r}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} is a file; the output of a training run is a folder")
    if (out / "policy.zip").exists() or (out / "dataset.npz").exists():
        raise ValueError(f"{out} already holds a BC run; choose another output folder")
    if resume and not has_checkpoint(out):
        raise ValueError(f"{out} holds no cut BC run to resume; leave out --resume to start one there")
    if not resume and has_checkpoint(out):
        raise ValueError(f"{out} holds a cut BC run; --resume continues it with the same settings")
    settings = BCSettings(tuple(verbs), modality, snr_db, noise, speakers, int(seed), episodes, dagger_iters,
                          dagger_episodes, float(beta), steps, tuple(int(h) for h in net_arch), batch_size, float(lr),
                          max_steps, float(action_noise), int(augment))
    if resume:
        check_same_settings(out, settings.to_json())
    return settings
