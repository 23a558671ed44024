"""stable-baselines3 callbacks of ``agents.sb3``: JSONL log, tqdm bar, held-out evaluation.

SB3's own ``progress_bar=True`` needs ``rich`` (``tqdm.rich``), which navir does
not depend on, so :class:`TqdmProgress` draws a plain tqdm bar instead.

:class:`HeldOutEval` measures success on fixed evaluation seeds with the same
episode recipe as :func:`agents.evaluate.evaluate` (episode ``i``: seed
``seed0 + i``, command ``commands[i % len(commands)]``, deterministic actions
through :class:`~agents.policy_io.SB3Policy`), so its figure is the one
``navir eval --policy sb3:... --seed SEED0`` reports for the same settings.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

from navir_avsr.lang.grammar import Command

from ..policy_io import SB3Policy
from ..runs import JsonlLog
from ..timing import sum_stats

__all__ = ["TqdmProgress", "TrainLog", "Checkpoints", "save_checkpoint", "prune_checkpoints",
           "HeldOutEval", "held_out_success", "vec_timing"]


def vec_timing(vec_env) -> dict:
    """Summed :meth:`~agents.timing.EnvTiming.timing_stats` of every env of a VecEnv."""
    return sum_stats(vec_env.env_method("timing_stats"))


class TqdmProgress(BaseCallback):
    """A tqdm bar over environment steps, from where this run (or the resumed one) starts to the target."""

    def __init__(self, total_timesteps: int, enabled: bool = True):
        super().__init__()
        self.total = int(total_timesteps)
        self.enabled = enabled
        self._bar = None
        self._shown = 0

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self._shown = self.model.num_timesteps
        self._bar = tqdm(total=self.total, initial=self._shown, unit="step", desc="train-policy",
                         disable=not self.enabled, dynamic_ncols=True)

    def _on_step(self) -> bool:
        self._bar.update(self.model.num_timesteps - self._shown)
        self._shown = self.model.num_timesteps
        buf = self.model.ep_success_buffer
        if buf:
            self._bar.set_postfix(train_success=f"{float(np.mean(buf)):.2f}", refresh=False)
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()


PREFIX = "ckpt"


def prune_checkpoints(folder: Path, keep: int = 3) -> None:
    """Keep the ``keep`` newest model zips and only the newest replay buffer (each is the buffer's full size)."""
    def steps(p: Path) -> int:
        return int(p.stem.rsplit("_", 2)[-2])

    zips = sorted(folder.glob(f"{PREFIX}_*_steps.zip"), key=steps)
    buffers = sorted(folder.glob(f"{PREFIX}_replay_buffer_*_steps.pkl"), key=steps)
    for p in zips[:-keep] + buffers[:-1]:
        p.unlink(missing_ok=True)


def save_checkpoint(model, folder: Path, replay_buffer: bool, log: JsonlLog | None = None) -> Path:
    """Save ``ckpt_<steps>_steps.zip`` (+ the replay buffer), named as :class:`Checkpoints` names them."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{PREFIX}_{model.num_timesteps}_steps.zip"
    model.save(path)
    if replay_buffer:
        model.save_replay_buffer(folder / f"{PREFIX}_replay_buffer_{model.num_timesteps}_steps.pkl")
    prune_checkpoints(folder)
    if log is not None:
        log.write("checkpoint", path=str(path), timesteps=model.num_timesteps)
    return path


class Checkpoints(CheckpointCallback):
    """SB3's ``CheckpointCallback`` (every ``save_freq`` calls, i.e. ``save_freq x n_envs`` env steps),
    then old files pruned (:func:`prune_checkpoints`) and the checkpoint logged."""

    def __init__(self, save_freq: int, folder: Path, replay_buffer: bool, log: JsonlLog):
        super().__init__(save_freq, str(folder), name_prefix=PREFIX, save_replay_buffer=replay_buffer)
        self.folder, self.log = Path(folder), log

    def _on_step(self) -> bool:
        saving = self.n_calls % self.save_freq == 0
        result = super()._on_step()
        if saving:
            prune_checkpoints(self.folder)
            self.log.write("checkpoint", path=self._checkpoint_path(extension="zip"),
                           timesteps=self.model.num_timesteps)
        return result


class _EveryN(BaseCallback):
    """Calls :meth:`fire` at the first step on or past each multiple of ``every`` env steps (resumed runs too)."""

    def __init__(self, every: int):
        super().__init__()
        self.every = max(1, int(every))
        self._next = 0
        self._t0_steps = 0

    def _next_after(self, steps: int) -> int:
        return (steps // self.every + 1) * self.every

    def _on_training_start(self) -> None:
        self._t0_steps = self.model.num_timesteps
        self._next = self._next_after(self.model.num_timesteps)

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self._next:
            self._next = self._next_after(self.model.num_timesteps)
            self.fire()
        return True

    def fire(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class TrainLog(_EveryN):
    """Every ``every`` env steps, a ``progress`` line: episodes, returns, training success, fps, time shares."""

    def __init__(self, log: JsonlLog, every: int, run_start: float):
        super().__init__(every)
        self.log, self.run_start = log, run_start

    def fire(self) -> None:
        self.write()

    def write(self) -> dict:
        m = self.model
        wall = time.perf_counter() - self.run_start
        eps = list(m.ep_info_buffer or [])
        return self.log.write(
            "progress", timesteps=m.num_timesteps, episodes_recent=len(eps),
            ep_return_mean=round(float(np.mean([e["r"] for e in eps])), 4) if eps else None,
            ep_length_mean=round(float(np.mean([e["l"] for e in eps])), 2) if eps else None,
            train_success_rate=round(float(np.mean(m.ep_success_buffer)), 4) if m.ep_success_buffer else None,
            run_wall_s=round(wall, 3),
            steps_per_s=round((m.num_timesteps - self._t0_steps) / wall, 2) if wall > 0 else None,
            timing=vec_timing(m.get_env()))


def held_out_success(policy: SB3Policy, env: gym.Env, commands: Sequence[Command], episodes: int,
                     seed0: int) -> dict:
    """Success rate of ``policy`` over ``episodes`` seeded episodes (the evaluator's recipe; see module doc)."""
    successes, correct, steps_total = 0, 0, 0
    t = time.perf_counter()
    for i in range(episodes):
        policy.reset()
        obs, info = env.reset(seed=seed0 + i, options={"command": commands[i % len(commands)]})
        correct += bool(info.get("decoded_correct"))
        terminated = truncated = False
        steps = 0
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            steps += 1
        successes += bool(info.get("is_success")) and bool(terminated)
        steps_total += steps
    return {"episodes": episodes, "successes": successes, "success_rate": round(successes / episodes, 6),
            "command_accuracy": round(correct / episodes, 6), "mean_steps": round(steps_total / episodes, 2),
            "seed0": seed0, "wall_s": round(time.perf_counter() - t, 3)}


class HeldOutEval(_EveryN):
    """Every ``every`` env steps, :func:`held_out_success` on the eval env; keeps the best model.

    Args:
        make_env: builds the (Dict-observation, decoded-command) eval env once, lazily.
        on_result: called with each result (the trainer keeps the last and best for the card).
        best_path: where the best-so-far model is saved (``.zip``).
    """

    def __init__(self, make_env: Callable[[], gym.Env], commands: Sequence[Command], episodes: int, seed0: int,
                 every: int, log: JsonlLog, best_path: Path | None = None,
                 on_result: Callable[[dict], None] | None = None):
        super().__init__(every)
        self._make_env, self._env = make_env, None
        self.commands, self.episodes, self.seed0 = tuple(commands), int(episodes), int(seed0)
        self.log, self.best_path, self.on_result = log, best_path, on_result
        self.best = -math.inf

    def fire(self) -> None:
        self.evaluate()

    def evaluate(self) -> dict:
        """Run the held-out episodes now, log them, save the best model; returns the result."""
        if self._env is None:
            self._env = self._make_env()
        result = held_out_success(SB3Policy(self.model), self._env, self.commands, self.episodes, self.seed0)
        result["timesteps"] = self.model.num_timesteps
        for key in ("success_rate", "command_accuracy", "mean_steps"):
            self.logger.record(f"eval/{key}", result[key])
        if result["success_rate"] > self.best and self.best_path is not None:
            self.best = result["success_rate"]
            self.model.save(self.best_path)
            result["saved_best"] = str(self.best_path)
        self.log.write("eval", **result)
        if self.on_result is not None:
            self.on_result(result)
        return result

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None
