"""Roll out episodes (the expert or the learner acting) and label every visited state with the expert."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

from ..policy_io import ACTION_SIZE, OBS_SIZE, policy_vector
from .labeler import ExpertLabeler

__all__ = ["collect"]


def collect(env: gym.Env, commands: Sequence, episodes: int, seed0: int, *, actor: Callable | None = None,
            beta: float = 1.0, rng: np.random.Generator | None = None, max_steps: int | None = None,
            noise: float = 0.0) -> dict:
    """Roll out ``episodes`` episodes and label every visited state with the expert.

    Args:
        env: a decoded-command env (``DecodeCommand`` or, for a reference, ``OracleCommand``).
        commands: episode ``i`` is told ``commands[i % len(commands)]``.
        seed0: episode ``i`` uses seed ``seed0 + i``.
        actor: the learner, ``(N, 94) float32 -> (N, 5)``; None = the expert acts throughout.
        beta: per step, the expert's action is executed with probability ``beta``, else the learner's.
        max_steps: cut collection episodes short (default: the env's time limit).
        noise: when the expert's action is executed, Gaussian noise of this spread is added to it
            (DART: the expert's labels then cover states just off its own path).

    Returns:
        ``obs`` (N, 94) float32, ``act`` (N, 5) float32 expert labels, ``episode`` (N,) int, and
        per-episode lists ``success`` / ``decoded_correct`` / ``steps`` (statistics only; not training input).
    """
    rng = rng or np.random.default_rng(seed0)
    labeler = ExpertLabeler()
    xs, ys, ep_idx, success, correct, lengths = [], [], [], [], [], []
    for i in range(episodes):
        obs, info = env.reset(seed=seed0 + i, options={"command": commands[i % len(commands)]})
        labeler.reset()
        correct.append(bool(info.get("decoded_correct")))
        steps, done, ok = 0, False, False
        while not done:
            x = policy_vector(obs)
            y = labeler.label(obs)
            if actor is not None and rng.random() >= beta:
                a = np.asarray(actor(x[None])[0], np.float32)
            elif noise > 0:
                a = np.clip(y + rng.normal(0.0, noise, ACTION_SIZE), -1.0, 1.0).astype(np.float32)
            else:
                a = y
            xs.append(x)
            ys.append(y)
            ep_idx.append(i)
            obs, _, terminated, truncated, info = env.step(a)
            steps += 1
            ok = bool(terminated and info.get("is_success"))
            done = terminated or truncated or (max_steps is not None and steps >= max_steps)
        success.append(ok)
        lengths.append(steps)
    return {"obs": np.asarray(xs, np.float32).reshape(-1, OBS_SIZE),
            "act": np.asarray(ys, np.float32).reshape(-1, ACTION_SIZE),
            "episode": np.asarray(ep_idx, np.int32), "success": success, "decoded_correct": correct,
            "steps": lengths}
