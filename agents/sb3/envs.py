"""The training envs of an SB3 run: monitored, flattened, decoded-command ``NavirCell-v0`` in a VecEnv.

Each env is :func:`agents.factory.make_env` (the modality's command wrapper; the
recognizer loaded in the env's own process), timed by :class:`agents.timing.EnvTiming`
and flattened by :class:`agents.policy_io.PolicyObservation` to the policy's vector.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from navir_avsr.lang.grammar import check_verbs

from ..factory import RecognizerSpec, check_modality, make_env, resolve_recognizer
from ..policy_io import PolicyObservation
from ..runs import TRAIN_MODALITIES, training_env_kwargs
from ..timing import EnvTiming, TimedRecognizer
from .config import DEFAULT_SNR_DB

__all__ = ["make_env_fn", "make_training_env"]


@dataclass
class _EnvFn:
    """Picklable env constructor for one rank (SubprocVecEnv ships it to a fresh process)."""

    env_kwargs: dict
    modality: str
    recognizer: Any
    rank: int

    def __call__(self) -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        # Loaded here, in the env's own process (one torch thread), and timed there.
        recognizer = resolve_recognizer(self.modality, self.recognizer)
        timed = TimedRecognizer(recognizer) if recognizer is not None else None
        env = PolicyObservation(EnvTiming(make_env(self.env_kwargs, self.modality, timed), timed))
        return Monitor(env, info_keywords=("is_success",))


def make_env_fn(verbs: Sequence[str], *, modality: str = "av", snr_db=DEFAULT_SNR_DB, noise: str = "machinery",
                speakers: str = "seen", reward_type: str = "dense", rank: int = 0,
                recognizer: RecognizerSpec = None, max_episode_steps: int | None = None,
                env_kwargs: Mapping[str, Any] | None = None) -> Callable[[], gym.Env]:
    """A zero-argument constructor of one monitored, flattened training env (see :func:`make_training_env`)."""
    check_modality(modality, TRAIN_MODALITIES)
    check_verbs(verbs)
    kw = training_env_kwargs(verbs, snr_db, noise, speakers, reward_type, max_episode_steps, env_kwargs)
    return _EnvFn(kw, modality, recognizer, rank)


def make_training_env(verbs: Sequence[str], *, modality: str = "av", snr_db=DEFAULT_SNR_DB,
                      noise: str = "machinery", speakers: str = "seen", reward_type: str = "dense", seed: int = 0,
                      n_envs: int = 1, vec: str = "auto", recognizer: RecognizerSpec = None,
                      max_episode_steps: int | None = None, env_kwargs: Mapping[str, Any] | None = None):
    """``n_envs`` seeded training envs in an SB3 VecEnv; observations are (OBS_SIZE,) float32 (no clip).

    Args:
        verbs: the verbs whose commands are drawn at reset.
        modality: ``av``, ``audio``, ``video`` (the shipped recognizer, decoded once per
            reset) or ``oracle`` (the true command; a reference only).
        snr_db, noise, speakers, reward_type: as in ``NavirCellEnv`` (defaults: -15..0 dB
            machinery noise, the recognizer's training speakers, dense shaping).
        seed: env ``k`` is seeded with ``seed + k`` at its first reset (:func:`agents.sb3.train` passes
            :func:`agents.seeds.training_seed`, so training episodes never replay evaluation seeds).
        vec: ``subproc`` (one process per env), ``dummy`` (all in this process) or
            ``auto`` (subproc when ``n_envs > 1``).
        recognizer: overrides the modality's shipped model: a navir model path or an
            ``(audio, frames) -> sentence`` callable (picklable for ``subproc``).
        max_episode_steps: overrides the registered time limit (300).
        env_kwargs: more ``gym.make`` arguments (e.g. a ``clip_source``).

    Raises:
        ValueError: bad modality, verbs, counts or vec kind.
        agents.factory.ModelUnavailableError: the modality's shipped model is missing
            (with ``dummy``; a subprocess reports it as a failed start).
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    if vec not in ("auto", "subproc", "dummy"):
        raise ValueError(f"vec must be 'auto', 'subproc' or 'dummy', got {vec!r}")
    fns = [make_env_fn(verbs, modality=modality, snr_db=snr_db, noise=noise, speakers=speakers,
                       reward_type=reward_type, rank=k, recognizer=recognizer, max_episode_steps=max_episode_steps,
                       env_kwargs=env_kwargs) for k in range(n_envs)]
    if vec == "subproc" or (vec == "auto" and n_envs > 1):
        # forkserver: a fresh interpreter per env, no MuJoCo / torch state copied by fork
        venv = SubprocVecEnv(fns, start_method="forkserver")
    else:
        venv = DummyVecEnv(fns)
    venv.seed(seed)
    return venv
