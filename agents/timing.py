"""Where a training env's time goes: the recognizer, the rest of reset, and stepping.

:class:`TimedRecognizer` wraps the ``(audio, frames) -> sentence`` callable
that :class:`~navir_env.wrappers.DecodeCommand` calls once per reset;
:class:`EnvTiming` (a wrapper above the command wrapper) times whole resets
(clip synthesis and noise, layout, task setup, decoding) and steps, and hands
the totals out through :meth:`EnvTiming.timing_stats`, which SB3's
``VecEnv.env_method`` reaches in subprocesses too; :func:`time_shares` turns
the totals into shares of a run's wall time.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from navir_env.wrappers import Recognize

__all__ = ["TimedRecognizer", "EnvTiming", "sum_stats", "time_shares"]


class TimedRecognizer:
    """A recognizer callable that counts its calls and the seconds spent inside it."""

    def __init__(self, recognize: Recognize):
        self.recognize = recognize
        self.calls = 0
        self.seconds = 0.0

    def __call__(self, audio: np.ndarray, frames: np.ndarray) -> str:
        t = time.perf_counter()
        try:
            return self.recognize(audio, frames)
        finally:
            self.seconds += time.perf_counter() - t
            self.calls += 1

    def info(self) -> dict:
        """The wrapped recognizer's ``info()`` (navir ``Recognizer``), so model names still reach logs."""
        inner = getattr(self.recognize, "info", None)
        return inner() if callable(inner) else {}


class EnvTiming(gym.Wrapper):
    """Accumulate reset and step wall time; read them with :meth:`timing_stats`.

    Args:
        env: the env with its command wrapper already applied.
        recognizer: the :class:`TimedRecognizer` inside that wrapper (None for the oracle).
    """

    def __init__(self, env: gym.Env, recognizer: TimedRecognizer | None = None):
        super().__init__(env)
        self._recognizer = recognizer
        self._resets = self._steps = 0
        self._reset_s = self._step_s = 0.0

    def reset(self, **kwargs):
        t = time.perf_counter()
        out = self.env.reset(**kwargs)
        self._reset_s += time.perf_counter() - t
        self._resets += 1
        return out

    def step(self, action):
        t = time.perf_counter()
        out = self.env.step(action)
        self._step_s += time.perf_counter() - t
        self._steps += 1
        return out

    def timing_stats(self) -> dict[str, Any]:
        """Totals since construction: resets, reset_s, decode_calls, decode_s, steps, step_s."""
        r = self._recognizer
        return {"resets": self._resets, "reset_s": self._reset_s,
                "decode_calls": r.calls if r is not None else 0, "decode_s": r.seconds if r is not None else 0.0,
                "steps": self._steps, "step_s": self._step_s}


def sum_stats(stats: list[dict[str, Any]]) -> dict[str, Any]:
    """Element-wise sum of several envs' :meth:`EnvTiming.timing_stats`."""
    keys = ("resets", "reset_s", "decode_calls", "decode_s", "steps", "step_s")
    return {k: sum(s.get(k, 0) for s in stats) for k in keys}


def time_shares(timing: dict[str, Any], wall_s: float, n_envs: int, subproc: bool) -> dict[str, Any]:
    """Time inside the recognizer, and in resets and steps, as shares of a loop's wall time.

    ``timing`` is :func:`sum_stats` of the envs; ``wall_s`` the loop's wall time (for
    training, ``model.learn`` with its held-out evaluations; env start-up is apart).
    In one process (DummyVecEnv) the envs' times add up on the wall clock; with one
    process per env they overlap, so each env's mean time is compared with the wall.
    """
    per = n_envs if subproc else 1

    def share(s):
        return round(s / per / wall_s, 4) if wall_s > 0 else None

    return {**{k: (round(v, 4) if isinstance(v, float) else v) for k, v in timing.items()},
            "learn_wall_s": round(wall_s, 3), "n_envs": n_envs, "processes": "one per env" if subproc else "one",
            "decode_share_of_wall": share(timing["decode_s"]), "reset_share_of_wall": share(timing["reset_s"]),
            "env_step_share_of_wall": share(timing["step_s"]),
            "ms_per_decode": round(1000 * timing["decode_s"] / timing["decode_calls"], 3)
            if timing["decode_calls"] else None}
