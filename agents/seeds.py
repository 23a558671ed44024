"""Episode seed ranges: evaluation episodes and training episodes never share a seed.

Evaluation: ``navir eval`` episode i uses ``--seed`` (default 0) + i, and the
held-out evaluations during and after training use ``EVAL_SEED0 + i``.
Training: every training episode (bc rollouts, sb3 training envs) is seeded
from ``TRAIN_SEED0 + --seed + ...`` (:func:`training_seed`), far above both
evaluation ranges, so no evaluation replays a training layout (a default
``navir eval`` reports a held-out figure).
"""

from __future__ import annotations

__all__ = ["EVAL_SEED0", "TRAIN_SEED0", "training_seed"]

EVAL_SEED0 = 1_000_000
TRAIN_SEED0 = 10_000_000


def training_seed(seed: int) -> int:
    """The first training episode seed of a run with ``--seed seed`` (>= 0): ``TRAIN_SEED0 + seed``.

    Raises:
        ValueError: ``seed`` is not an integer >= 0.
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    return TRAIN_SEED0 + seed
