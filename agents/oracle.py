"""``OracleCommand``: the TRUE spoken command as the policy's decoded command.

A reference upper bound only: it measures the control side as if the
recognizer were perfect (command accuracy 1.0 by construction). Real
evaluation goes through :class:`navir_env.wrappers.DecodeCommand` with a
recognizer; no policy result that claims to hear the operator may use this.
"""

from __future__ import annotations

from navir_avsr.lang.grammar import Command
from navir_env.wrappers import CommandWrapper

__all__ = ["OracleCommand"]


class OracleCommand(CommandWrapper):
    """Put the true command's one-hot (from ``info["command"]`` at reset) into ``obs["command"]``.

    REFERENCE UPPER BOUND ONLY: this wrapper reads the ground truth that a real
    pipeline must recognise from the noisy clip. The observation space and the
    extra ``info`` keys (``decoded_sentence``, ``decoded_command``,
    ``decoded_correct``) are those of :class:`~navir_env.wrappers.DecodeCommand`
    (both are :class:`~navir_env.wrappers.CommandWrapper`), so policies and
    evaluation code run unchanged on either.

    Args:
        env: a ``NavirCellEnv`` (or a wrapper of one) whose ``info`` carries ``command`` and ``sentence``.
    """

    def _decode(self, obs: dict, info: dict) -> tuple[str, Command | None]:
        return info.get("sentence", ""), info["command"]
