"""``OracleCommand``: the TRUE spoken command as the policy's decoded command.

A reference upper bound only: it measures the control side as if the
recognizer were perfect (command accuracy 1.0 by construction). Real
evaluation goes through :class:`navir_env.wrappers.DecodeCommand` with a
recognizer; no policy result that claims to hear the operator may use this.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from navir_env.wrappers import COMMAND_SIZE, command_one_hot

__all__ = ["OracleCommand"]


class OracleCommand(gym.Wrapper):
    """Put the true command's one-hot (from ``info["command"]`` at reset) into ``obs["command"]``.

    REFERENCE UPPER BOUND ONLY: this wrapper reads the ground truth that a real
    pipeline must recognise from the noisy clip. The observation space and the
    extra ``info`` keys (``decoded_sentence``, ``decoded_command``,
    ``decoded_correct``) are those of :class:`~navir_env.wrappers.DecodeCommand`,
    so policies and evaluation code run unchanged on either.

    Args:
        env: a ``NavirCellEnv`` (or a wrapper of one) whose ``info`` carries ``command`` and ``sentence``.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.observation_space
        if not isinstance(base, spaces.Dict) or "command" not in base.spaces:
            raise ValueError("OracleCommand wraps an env whose Dict observation has a 'command' clip")
        self.observation_space = spaces.Dict({
            **{k: v for k, v in base.spaces.items() if k != "command"},
            "command": spaces.Box(0.0, 1.0, (COMMAND_SIZE,), np.float32),
        })
        self._one_hot = command_one_hot(None)
        self._decode_info: dict[str, Any] = {}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        command = info["command"]
        self._one_hot = command_one_hot(command)
        self._decode_info = {"decoded_sentence": info.get("sentence", ""), "decoded_command": command,
                             "decoded_correct": True}
        return self._replace(obs), {**info, **self._decode_info}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._replace(obs), reward, terminated, truncated, {**info, **self._decode_info}

    def _replace(self, obs: dict) -> dict:
        return {**{k: v for k, v in obs.items() if k != "command"}, "command": self._one_hot.copy()}
