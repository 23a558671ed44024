"""A BC run's checkpoint: everything after a finished DAgger iteration, so a cut run resumes there.

``OUT/checkpoint/`` holds ``state.json`` (the settings, the finished iterations' log rows, the
timings, the random generator's state and which iteration the other two files belong to),
``data_<k>.npz`` (every sample collected so far and the augmented copies) and ``actor_<k>.zip``
(the SAC model after iteration ``k``'s fit). Each file is written whole under a temporary name and
renamed; ``state.json`` is written last and names its iteration's files, so a run killed while
saving leaves the previous checkpoint readable. The files of earlier iterations are removed after.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from navir_avsr.runtime.atomic import atomic_write

from ..runs import RunSettings

__all__ = ["CHECKPOINT_DIR", "DATA_KEYS", "save_checkpoint", "load_checkpoint", "has_checkpoint", "check_same_settings"]

CHECKPOINT_DIR = "checkpoint"
#: The arrays of the aggregated data, as ``train_bc`` keeps them (lists of per-iteration arrays).
DATA_KEYS = ("obs", "act", "iteration", "episode", "aug_obs", "aug_act")


def has_checkpoint(out: str | os.PathLike) -> bool:
    """Whether ``out`` holds the checkpoint of a cut BC run."""
    return (Path(out) / CHECKPOINT_DIR / "state.json").is_file()


def _state(out: str | os.PathLike) -> dict:
    try:
        return json.loads((Path(out) / CHECKPOINT_DIR / "state.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{out} holds no BC checkpoint to resume ({exc})") from None


def check_same_settings(out: str | os.PathLike, settings: dict) -> None:
    """Refuse to resume the cut run in ``out`` with other settings (``settings``: ``BCSettings.to_json()``).

    Raises:
        ValueError: no checkpoint, or the names of the settings that differ.
    """
    _same_settings(out, _state(out)["settings"], settings)


def _same_settings(out: str | os.PathLike, saved: dict, settings: dict) -> None:
    mine = json.loads(json.dumps(settings, default=str))
    if saved != mine:
        differ = sorted(k for k in set(saved) | set(mine) if saved.get(k) != mine.get(k))
        raise ValueError(f"{out} holds a BC run with other settings ({', '.join(differ)}); resume it with its own "
                         f"settings, or start a new output folder")


def save_checkpoint(out: str | os.PathLike, settings: RunSettings, data: dict[str, list], iterations: list[dict],
                    timings: dict[str, float], rng: np.random.Generator, model) -> None:
    """Save the state after the last finished iteration (``len(iterations) - 1``); see the module docstring."""
    folder = Path(out) / CHECKPOINT_DIR
    folder.mkdir(parents=True, exist_ok=True)
    k = len(iterations) - 1
    arrays = {}
    for key in DATA_KEYS:
        parts = data[key]
        arrays[key] = np.concatenate(parts) if parts else np.zeros(0, np.float32)
        arrays[f"{key}_lengths"] = np.asarray([len(p) for p in parts], np.int64)

    def write_npz(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)

    def write_actor(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            model.save(f)

    atomic_write(folder / f"data_{k}.npz", write_npz)
    atomic_write(folder / f"actor_{k}.zip", write_actor)
    state = {"iteration": k, "settings": settings.to_json(), "iterations": iterations, "timings": timings,
             "rng": rng.bit_generator.state}
    atomic_write(folder / "state.json",
                 lambda tmp: tmp.write_text(json.dumps(state, default=str) + "\n", encoding="utf-8"))
    for old in list(folder.glob("data_*.npz")) + list(folder.glob("actor_*.zip")):
        if old.stem.rsplit("_", 1)[1] != str(k):
            old.unlink(missing_ok=True)


def load_checkpoint(out: str | os.PathLike, settings: RunSettings, model, rng: np.random.Generator) -> dict[str, Any]:
    """Restore a cut run into ``model`` and ``rng``; returns ``data`` (lists as ``train_bc`` keeps them),
    ``iterations`` and ``timings``.

    Raises:
        ValueError: no checkpoint, or one of a run with other settings.
    """
    folder = Path(out) / CHECKPOINT_DIR
    state = _state(out)
    _same_settings(out, state["settings"], settings.to_json())
    k = state["iteration"]
    with np.load(folder / f"data_{k}.npz") as z:
        data = {}
        for key in DATA_KEYS:
            cuts = np.cumsum(z[f"{key}_lengths"])[:-1]
            data[key] = list(np.split(z[key], cuts)) if len(z[f"{key}_lengths"]) else []
    model.set_parameters(str(folder / f"actor_{k}.zip"), exact_match=True, device="cpu")
    rng.bit_generator.state = state["rng"]
    return {"data": data, "iterations": state["iterations"], "timings": state["timings"]}
