"""The files of a training run folder that say where it stands: its checkpoints and ``run.json``."""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

from ..runs import RunSettings

__all__ = ["latest_checkpoint", "record_run"]

_CKPT = re.compile(r"^ckpt_(\d+)_steps\.zip$")


def latest_checkpoint(out_dir: str | os.PathLike) -> tuple[Path, Path | None, int] | None:
    """``(model zip, replay buffer pkl or None, timesteps)`` of the newest checkpoint, or None."""
    folder = Path(out_dir) / "checkpoints"
    found = sorted(((int(m.group(1)), p) for p in folder.glob("ckpt_*_steps.zip") if (m := _CKPT.match(p.name))),
                   key=lambda t: t[0])
    if not found:
        return None
    steps, path = found[-1]
    buffer = folder / f"ckpt_replay_buffer_{steps}_steps.pkl"
    return path, (buffer if buffer.is_file() else None), steps


def record_run(out: Path, settings: RunSettings, state: dict | None, start: int, end: int, wall: float,
               timing: dict, interrupted: bool) -> dict:
    """Append one (resumed) run's entry to ``out/run.json`` (written atomically); returns the new state."""
    state = dict(state or {"settings": settings.to_json(), "runs": []})
    state["runs"] = list(state["runs"]) + [{"from_timesteps": start, "to_timesteps": end, "wall_s": round(wall, 3),
                                            "interrupted": interrupted, "timing": timing,
                                            "finished_unix": round(time.time(), 3)}]
    tmp = out / "run.json.tmp"
    tmp.write_text(json.dumps(state, indent=2, default=str) + "\n", encoding="utf-8")
    os.replace(tmp, out / "run.json")
    return state
