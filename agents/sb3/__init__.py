"""Train stable-baselines3 SAC / PPO policies on *decoded* commands in ``NavirCell-v0``.

Each training env is ``gym.make("NavirCell-v0", reward_type="dense", ...)``
(the per-task dense shaping of :mod:`navir_env.tasks`, success terminates),
seen through :class:`~navir_env.wrappers.DecodeCommand` (the recognizer runs
once per reset on the noisy clip; its one-hot is all the policy hears) and
flattened by :class:`~agents.policy_io.PolicyObservation` to the
(:data:`~agents.policy_io.OBS_SIZE`,) vector robot | objects | decoded command | focus. ``modality="oracle"`` swaps in
:class:`~agents.oracle.OracleCommand` (the true command): a control-side
reference only, marked so in every log and card.

Why a flat Box (``MlpPolicy``) rather than the Dict + ``MultiInputPolicy``:
SB3's ``CombinedExtractor`` would only flatten and concatenate the same three
keys (without the derived ``focus`` block); the explicit allow-list guarantees that
nothing but those keys (no clip, no later addition to the env) reaches a
replay buffer, the plain ``ReplayBuffer`` stores one flat float32 row per
transition, and the evaluator reuses the same flattening
(:func:`~agents.policy_io.policy_vector`).

A run folder ``out_dir`` holds::

    run.json            settings and one entry per (resumed) run: steps, wall time, time shares
    log.jsonl           start / progress / eval / checkpoint / end events
    sb3/                SB3's own logger (progress.csv; TensorBoard events when tensorboard is installed)
    checkpoints/        ckpt_<steps>_steps.zip (+ ckpt_replay_buffer_<steps>_steps.pkl for SAC)
    best.zip            the model with the best held-out success so far
    policy.zip          the final policy (``navir eval --policy sb3:OUT/policy.zip``)
    policy.json         its card

Resume (``resume=True``) loads the newest checkpoint (and, for SAC, its replay
buffer) and trains on to ``timesteps`` in total; an interrupted run (Ctrl-C, or SIGTERM
under ``navir``) saves a checkpoint before it stops. Replay buffers and resumed checkpoints are
read with SB3's plain loaders (pickle), so resume only your own runs.

Modules, one job each: :mod:`.config` (settings, defaults, checks),
:mod:`.envs` (the training VecEnv), :mod:`.run_folder` (checkpoints,
``run.json``), :mod:`.callbacks` (logging, checkpoints, held-out evaluation
during training), :mod:`.card` (``policy.json``), :mod:`.trainer` (``train``).
The public names are re-exported here; episode seeds live in :mod:`agents.seeds`.
"""

from __future__ import annotations

from ..runs import ORACLE_NOTE, TRAIN_MODALITIES, training_env_kwargs
from ..seeds import EVAL_SEED0, TRAIN_SEED0, training_seed
from .config import DEFAULT_SNR_DB, TrainSettings, check_run, default_hyperparameters
from .envs import make_env_fn, make_training_env
from .run_folder import latest_checkpoint
from .trainer import train

__all__ = ["TRAIN_MODALITIES", "DEFAULT_SNR_DB", "EVAL_SEED0", "TRAIN_SEED0", "ORACLE_NOTE", "training_seed",
           "TrainSettings", "default_hyperparameters", "training_env_kwargs", "make_env_fn", "make_training_env",
           "latest_checkpoint", "check_run", "train"]
