"""Train stable-baselines3 SAC / PPO policies on *decoded* commands in ``NavirCell-v0``.

Each training env is ``gym.make("NavirCell-v0", reward_type="dense", ...)``
(the per-task dense shaping of :mod:`navir_env.tasks`, success terminates),
seen through :class:`~navir_env.wrappers.DecodeCommand` (the recognizer runs
once per reset on the noisy clip; its one-hot is all the policy hears) and
flattened by :class:`~agents.policy_io.PolicyObservation` to the (94,) vector
robot | objects | decoded command. ``modality="oracle"`` swaps in
:class:`~agents.oracle.OracleCommand` (the true command): a control-side
reference only, marked so in every log and card.

Why a flat Box (``MlpPolicy``) rather than the Dict + ``MultiInputPolicy``:
SB3's ``CombinedExtractor`` would only flatten and concatenate the same three
keys, so the networks are the same; the explicit allow-list guarantees that
nothing but those keys (no clip, no later addition to the env) reaches a
replay buffer, the plain ``ReplayBuffer`` stores one 94-float row per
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
buffer) and trains on to ``timesteps`` in total; an interrupted run (Ctrl-C)
saves a checkpoint before it stops. Replay buffers and resumed checkpoints are
read with SB3's plain loaders (pickle), so resume only your own runs.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import gymnasium as gym
import numpy as np

from navir_avsr.lang.grammar import VERBS

from .policy_io import ALGOS, PolicyObservation
from .timing import EnvTiming, TimedRecognizer

__all__ = ["TRAIN_MODALITIES", "DEFAULT_SNR_DB", "EVAL_SEED0", "TRAIN_SEED0", "training_seed", "TrainSettings", "default_hyperparameters",
           "make_env_fn", "make_training_env", "latest_checkpoint", "check_run", "train"]

TRAIN_MODALITIES = ("av", "audio", "video", "oracle")
DEFAULT_SNR_DB = (-15.0, 0.0)
#: Episode seeds. Evaluation: ``navir eval`` episode i uses ``--seed`` (default 0) + i, and the
#: held-out evaluations during and after training use ``EVAL_SEED0 + i``. Training: every
#: training episode (bc rollouts, sb3 training envs) is seeded from ``TRAIN_SEED0 + --seed + ...``
#: (:func:`training_seed`), far above both evaluation ranges, so no evaluation replays a
#: training layout (a default ``navir eval`` reports a held-out figure).
EVAL_SEED0 = 1_000_000
TRAIN_SEED0 = 10_000_000


def training_seed(seed: int) -> int:
    """The first training episode seed of a run with ``--seed seed`` (>= 0): ``TRAIN_SEED0 + seed``."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    return TRAIN_SEED0 + seed
ORACLE_NOTE = ("oracle: trained and evaluated on the TRUE command (a control-side reference); "
               "not a policy that hears the operator")
Recognizer = Callable[[np.ndarray, np.ndarray], str]


def default_hyperparameters(algo: str, n_envs: int) -> dict[str, Any]:
    """The SB3 keyword arguments ``train`` uses unless ``algo_kwargs`` overrides them.

    SAC: one gradient step per collected transition (``gradient_steps=-1``, whatever
    ``n_envs``), gamma 0.97 (episodes are at most 300 control steps and success ends
    them). PPO: 256 steps per env per rollout.
    """
    if algo == "sac":
        return {"learning_rate": 3e-4, "buffer_size": 300_000, "learning_starts": 1_000, "batch_size": 256,
                "tau": 0.005, "gamma": 0.97, "train_freq": 1, "gradient_steps": -1,
                "policy_kwargs": {"net_arch": [256, 256]}}
    if algo == "ppo":
        n_steps = 256
        return {"learning_rate": 3e-4, "n_steps": n_steps, "batch_size": 64 if n_steps * n_envs >= 64 else n_steps,
                "n_epochs": 10, "gamma": 0.97, "gae_lambda": 0.95, "ent_coef": 0.0,
                "policy_kwargs": {"net_arch": [256, 256]}}
    raise ValueError(f"unknown algo {algo!r}; expected one of {ALGOS}")


# -- environments --------------------------------------------------------------------------------
def _load_recognizer(modality: str, recognizer: Recognizer | str | os.PathLike | None) -> Recognizer | None:
    """The recognizer callable of this process (None for the oracle); torch gets one thread."""
    if modality == "oracle":
        return None
    if recognizer is None:
        from .evaluate import recognizer_factory

        return recognizer_factory(modality)  # the shipped model; ModelUnavailableError while it is missing
    if isinstance(recognizer, (str, os.PathLike)):
        from navir_avsr.model.recognizer import Recognizer as NavirRecognizer

        return NavirRecognizer.load(recognizer, threads=1)
    if not callable(recognizer):
        raise ValueError(f"recognizer must be a model name, a path or a callable, got {type(recognizer).__name__}")
    return recognizer


@dataclass
class _EnvFn:
    """Picklable env constructor for one rank (SubprocVecEnv ships it to a fresh process)."""

    env_kwargs: dict
    modality: str
    recognizer: Any
    rank: int

    def __call__(self) -> gym.Env:
        import navir_env  # noqa: F401  (registers NavirCell-v0 in this process)
        from stable_baselines3.common.monitor import Monitor

        from .oracle import OracleCommand
        from navir_env.wrappers import DecodeCommand

        recognizer = _load_recognizer(self.modality, self.recognizer)
        env = gym.make("NavirCell-v0", **self.env_kwargs)
        timed = None
        if recognizer is None:
            env = OracleCommand(env)
        else:
            timed = TimedRecognizer(recognizer)
            env = DecodeCommand(env, recognizer=timed)
        env = PolicyObservation(EnvTiming(env, timed))
        return Monitor(env, info_keywords=("is_success",))


def _env_kwargs(verbs: Sequence[str], snr_db, noise: str, speakers: str, reward_type: str,
                max_episode_steps: int | None, env_kwargs: Mapping[str, Any] | None) -> dict:
    kw = {"snr_db": snr_db, "noise": noise, "speakers": speakers, "reward_type": reward_type,
          "verbs": tuple(verbs), "control": "ee", **dict(env_kwargs or {})}
    if max_episode_steps is not None:
        kw["max_episode_steps"] = int(max_episode_steps)
    return kw


def make_env_fn(verbs: Sequence[str], *, modality: str = "av", snr_db=DEFAULT_SNR_DB, noise: str = "machinery",
                speakers: str = "seen", reward_type: str = "dense", rank: int = 0,
                recognizer: Recognizer | str | os.PathLike | None = None, max_episode_steps: int | None = None,
                env_kwargs: Mapping[str, Any] | None = None) -> Callable[[], gym.Env]:
    """A zero-argument constructor of one monitored, flattened training env (see :func:`make_training_env`)."""
    _check_modality(modality)
    _check_verbs(verbs)
    kw = _env_kwargs(verbs, snr_db, noise, speakers, reward_type, max_episode_steps, env_kwargs)
    return _EnvFn(kw, modality, recognizer, rank)


def make_training_env(verbs: Sequence[str], *, modality: str = "av", snr_db=DEFAULT_SNR_DB,
                      noise: str = "machinery", speakers: str = "seen", reward_type: str = "dense", seed: int = 0,
                      n_envs: int = 1, vec: str = "auto", recognizer: Recognizer | str | os.PathLike | None = None,
                      max_episode_steps: int | None = None, env_kwargs: Mapping[str, Any] | None = None):
    """``n_envs`` seeded training envs in an SB3 VecEnv; observations are (94,) float32 (no clip).

    Args:
        verbs: the verbs whose commands are drawn at reset.
        modality: ``av``, ``audio``, ``video`` (the shipped recognizer, decoded once per
            reset) or ``oracle`` (the true command; a reference only).
        snr_db, noise, speakers, reward_type: as in ``NavirCellEnv`` (defaults: -15..0 dB
            machinery noise, the recognizer's training speakers, dense shaping).
        seed: env ``k`` is seeded with ``seed + k`` at its first reset (:func:`train` passes
            :func:`training_seed`, so training episodes never replay evaluation seeds).
        vec: ``subproc`` (one process per env), ``dummy`` (all in this process) or
            ``auto`` (subproc when ``n_envs > 1``).
        recognizer: overrides the modality's shipped model: a navir model path or an
            ``(audio, frames) -> sentence`` callable (picklable for ``subproc``).
        max_episode_steps: overrides the registered time limit (300).
        env_kwargs: more ``gym.make`` arguments (e.g. a ``clip_source``).

    Raises:
        ValueError: bad modality, verbs, counts or vec kind.
        agents.evaluate.ModelUnavailableError: the modality's shipped model is missing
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


def _check_modality(modality: str) -> None:
    if modality not in TRAIN_MODALITIES:
        raise ValueError(f"unknown modality {modality!r}; expected one of {TRAIN_MODALITIES}")


def _check_verbs(verbs: Sequence[str]) -> None:
    unknown = [v for v in verbs if v not in VERBS]
    if unknown or not verbs:
        raise ValueError(f"unknown verbs {unknown}; expected a non-empty subset of {VERBS}")


# -- run folder ------------------------------------------------------------------------------------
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


@dataclass
class TrainSettings:
    """What defines a run; stored in ``run.json`` and checked again on resume."""

    algo: str
    verbs: tuple[str, ...]
    modality: str
    snr_db: Any
    noise: str
    speakers: str
    reward_type: str
    seed: int
    n_envs: int
    max_episode_steps: int | None
    hyperparameters: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["verbs"] = list(self.verbs)
        d["snr_db"] = list(self.snr_db) if isinstance(self.snr_db, (tuple, list)) else self.snr_db
        return d


_MUST_MATCH = ("algo", "verbs", "modality", "reward_type", "max_episode_steps")


def _check_resumable(out: Path, settings: TrainSettings, resume: bool) -> dict | None:
    run_file = out / "run.json"
    ckpt = latest_checkpoint(out)
    if not resume:
        if ckpt is not None or run_file.is_file():
            raise ValueError(f"{out} already holds a training run; pass resume=True (--resume) to continue it, "
                             f"or choose another output folder")
        return None
    if ckpt is None or not run_file.is_file():
        raise ValueError(f"nothing to resume in {out}: no run.json and checkpoints/ckpt_*_steps.zip")
    state = json.loads(run_file.read_text(encoding="utf-8"))
    old, new = state["settings"], settings.to_json()
    diff = {k: (old.get(k), new[k]) for k in _MUST_MATCH if old.get(k) != new[k]}
    if diff:
        raise ValueError(f"cannot resume {out} with other settings: " +
                         ", ".join(f"{k} was {a!r}, now {b!r}" for k, (a, b) in diff.items()))
    return state


def _versions() -> dict:
    import gymnasium
    import mujoco
    import stable_baselines3
    import torch

    from navir_avsr import __version__

    return {"navir": __version__, "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
            "mujoco": mujoco.__version__, "gymnasium": gymnasium.__version__, "numpy": np.__version__,
            "python": sys.version.split()[0]}


def _tensorboard_available() -> bool:
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        return False
    return True


def _decode_share(timing: dict, wall_s: float, n_envs: int, subproc: bool) -> dict:
    """Time inside the recognizer, and in resets and steps, as shares of the learning loop's wall time
    (``model.learn``, held-out evaluations included; env start-up is ``setup_s``).

    In one process (DummyVecEnv) the envs' times add up on the wall clock; with one
    process per env they overlap, so each env's mean time is compared with the wall.
    """
    per = n_envs if subproc else 1
    share = (lambda s: round(s / per / wall_s, 4) if wall_s > 0 else None)
    return {**{k: (round(v, 4) if isinstance(v, float) else v) for k, v in timing.items()},
            "learn_wall_s": round(wall_s, 3), "n_envs": n_envs, "processes": "one per env" if subproc else "one",
            "decode_share_of_wall": share(timing["decode_s"]), "reset_share_of_wall": share(timing["reset_s"]),
            "env_step_share_of_wall": share(timing["step_s"]),
            "ms_per_decode": round(1000 * timing["decode_s"] / timing["decode_calls"], 3)
            if timing["decode_calls"] else None}


# -- training ------------------------------------------------------------------------------------
def check_run(algo: str, verbs: Sequence[str], timesteps: int, envs: int, out_dir: str | os.PathLike, *,
              modality: str = "av", resume: bool = False, eval_freq: int = 10_000, eval_episodes: int = 20,
              checkpoint_freq: int = 20_000, log_freq: int = 2_000, snr_db=DEFAULT_SNR_DB, noise: str = "machinery",
              speakers: str = "seen", reward_type: str = "dense", seed: int = 0,
              algo_kwargs: Mapping[str, Any] | None = None,
              max_episode_steps: int | None = None) -> tuple[TrainSettings, dict | None]:
    """Every check :func:`train` makes of its arguments and run folder, without doing any work.

    Returns:
        ``(settings, state)``: the run's settings and, when resuming, the stored ``run.json``.

    Raises:
        ValueError: see :func:`train`.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; expected one of {ALGOS}")
    _check_modality(modality)
    _check_verbs(verbs)
    for name, value, low in (("timesteps", timesteps, 1), ("envs", envs, 1), ("eval_freq", eval_freq, 0),
                             ("eval_episodes", eval_episodes, 1), ("checkpoint_freq", checkpoint_freq, 1),
                             ("log_freq", log_freq, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    training_seed(seed)  # a seed >= 0
    if reward_type not in ("dense", "sparse"):
        raise ValueError(f"unknown reward_type {reward_type!r}; expected 'dense' or 'sparse'")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} is a file; the output of a training run is a folder")
    hyper = {**default_hyperparameters(algo, envs), **dict(algo_kwargs or {})}
    settings = TrainSettings(algo, tuple(verbs), modality, snr_db, noise, speakers, reward_type, int(seed), envs,
                             max_episode_steps, json.loads(json.dumps(hyper, default=str)))
    return settings, _check_resumable(out, settings, resume)


def train(algo: str, verbs: Sequence[str], timesteps: int, envs: int, out_dir: str | os.PathLike, *,
          modality: str = "av", resume: bool = False, eval_freq: int = 10_000, eval_episodes: int = 20,
          eval_snr_db: float | None = -10.0, eval_speakers: str = "unseen", checkpoint_freq: int = 20_000,
          log_freq: int = 2_000, snr_db=DEFAULT_SNR_DB, noise: str = "machinery", speakers: str = "seen",
          reward_type: str = "dense", seed: int = 0, vec: str = "auto", progress: bool = True,
          algo_kwargs: Mapping[str, Any] | None = None, recognizer: Recognizer | str | os.PathLike | None = None,
          max_episode_steps: int | None = None, env_kwargs: Mapping[str, Any] | None = None,
          torch_threads: int = 1, command: str | None = None) -> dict:
    """Train (or resume) a SAC / PPO policy on decoded commands; returns the final card.

    Args:
        algo: ``sac`` or ``ppo``.
        verbs: the verbs trained on (commands drawn uniformly over them).
        timesteps: total env steps of the run (a resumed run trains on up to this total).
        envs: number of parallel envs.
        out_dir: the run folder (see the module docstring).
        modality: ``av`` / ``audio`` / ``video`` (shipped recognizer) or ``oracle`` (reference).
        resume: continue the newest checkpoint in ``out_dir`` (settings must match).
        eval_freq, eval_episodes: held-out evaluation every ``eval_freq`` env steps (0 = only
            at the end) over ``eval_episodes`` episodes; seeds from :data:`EVAL_SEED0`.
        eval_snr_db, eval_speakers: the evaluation condition (default -10 dB, unseen speakers).
        checkpoint_freq, log_freq: env steps between checkpoints / JSONL progress lines.
        snr_db, noise, speakers, reward_type, seed, vec, recognizer, max_episode_steps,
            env_kwargs: see :func:`make_training_env`.
        progress: draw a tqdm bar.
        algo_kwargs: overrides of :func:`default_hyperparameters`.
        torch_threads: torch threads of the learner process.
        command: the command line to record in the card (default: ``sys.argv``).

    Returns:
        The card written to ``out_dir/policy.json``.

    Raises:
        ValueError: bad settings, an occupied ``out_dir`` without ``resume``, or a
            resume with different settings, all before any env starts.
    """
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import configure

    from .evaluate import check_model, episode_commands, make_env, model_name
    from .sb3_callbacks import Checkpoints, HeldOutEval, JsonlLog, TqdmProgress, TrainLog, vec_timing

    settings, state = check_run(algo, verbs, timesteps, envs, out_dir, modality=modality, resume=resume,
                                eval_freq=eval_freq, eval_episodes=eval_episodes, checkpoint_freq=checkpoint_freq,
                                log_freq=log_freq, snr_db=snr_db, noise=noise, speakers=speakers,
                                reward_type=reward_type, seed=seed, algo_kwargs=algo_kwargs,
                                max_episode_steps=max_episode_steps)
    out = Path(out_dir)
    hyper = {**default_hyperparameters(algo, envs), **dict(algo_kwargs or {})}
    if recognizer is None:
        check_model(modality)  # a missing shipped model fails here, not inside env processes
    torch.set_num_threads(torch_threads)  # the CPU is shared with the env processes
    # The eval env lives in this process: its recognizer is loaded here (never pickled over), and
    # loading it first proves the model or path works before anything starts.
    eval_recognizer = _load_recognizer(modality, recognizer)
    out.mkdir(parents=True, exist_ok=True)

    run_index = len(state["runs"]) if state else 0
    log = JsonlLog(out / "log.jsonl")
    commands = episode_commands(verbs)
    t_start = time.perf_counter()
    # A resumed run gets fresh env seeds, so it does not replay the first run's episodes.
    venv = make_training_env(verbs, modality=modality, snr_db=snr_db, noise=noise, speakers=speakers,
                             reward_type=reward_type, seed=training_seed(seed) + 7919 * run_index, n_envs=envs, vec=vec,
                             recognizer=recognizer, max_episode_steps=max_episode_steps, env_kwargs=env_kwargs)
    subproc = type(venv).__name__ == "SubprocVecEnv"
    cls = SAC if algo == "sac" else PPO
    try:
        if state is not None:
            ckpt, buffer, _ = latest_checkpoint(out)
            model = cls.load(ckpt, env=venv, device="cpu")
            if buffer is not None and algo == "sac":
                model.load_replay_buffer(buffer)
            log.write("resume", checkpoint=str(ckpt), replay_buffer=str(buffer) if buffer else None,
                      timesteps=model.num_timesteps, run_index=run_index)
        else:
            model = cls("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **hyper)
        formats = ["csv"] + (["tensorboard"] if _tensorboard_available() else [])
        model.set_logger(configure(str(out / "sb3"), formats))
        start_steps = model.num_timesteps
        log.write("start", settings=settings.to_json(), run_index=run_index, from_timesteps=start_steps,
                  target_timesteps=timesteps, logger_formats=formats, vec=type(venv).__name__,
                  note=ORACLE_NOTE if modality == "oracle" else None)

        eval_kwargs = _env_kwargs(verbs, eval_snr_db, noise, eval_speakers, reward_type, max_episode_steps,
                                  env_kwargs)
        results: list[dict] = []
        evaluator = HeldOutEval(lambda: make_env(eval_kwargs, modality, eval_recognizer), commands,
                                eval_episodes, EVAL_SEED0, eval_freq or 10 ** 18, log, out / "best.zip",
                                on_result=results.append)
        callbacks = [TqdmProgress(timesteps, progress), TrainLog(log, log_freq, t_start),
                     Checkpoints(max(checkpoint_freq // envs, 1), out / "checkpoints", algo == "sac", log)]
        if eval_freq:
            callbacks.append(evaluator)
        interrupted = False
        t_learn = time.perf_counter()  # time shares are of the learning loop, not of env start-up
        try:
            remaining = timesteps - model.num_timesteps
            if remaining > 0:
                model.learn(remaining, callback=CallbackList(callbacks), reset_num_timesteps=False,
                            log_interval=1 if algo == "ppo" else 10)
        except KeyboardInterrupt:
            interrupted = True
        # Always, even if the callback saved this step: SB3 calls callbacks before it stores the
        # step's transition, so the callback's replay buffer lacks the last one.
        _save_checkpoint(model, out, algo, log)
        train_wall = time.perf_counter() - t_start
        try:
            timing = _decode_share(vec_timing(venv), time.perf_counter() - t_learn, envs, subproc)
            timing["setup_s"] = round(t_learn - t_start, 3)
        except Exception as exc:  # noqa: BLE001 - e.g. env processes already stopped by Ctrl-C
            timing = {"error": f"{type(exc).__name__}: {exc}", "wall_s": round(train_wall, 3)}
        if interrupted:
            _record_run(out, settings, state, start_steps, model.num_timesteps, train_wall, timing, True)
            log.write("interrupted", timesteps=model.num_timesteps, wall_s=round(train_wall, 3))
            raise KeyboardInterrupt
        if getattr(evaluator, "model", None) is None:
            evaluator.init_callback(model)
        # The card's figure is measured on the final weights (the callback may just have done it).
        final = results[-1] if results and results[-1]["timesteps"] == model.num_timesteps else evaluator.evaluate()
        evaluator.close()
        state = _record_run(out, settings, state, start_steps, model.num_timesteps, train_wall, timing, False)
        model.save(out / "policy.zip")
        recognizer_name = _recognizer_name(modality, recognizer, eval_recognizer, model_name)
        card = _card(settings, model.num_timesteps, state, final, results, timing, recognizer_name, command,
                     eval_snr_db, eval_speakers, noise, verbs, out)
        (out / "policy.json").write_text(json.dumps(card, indent=2, default=str) + "\n", encoding="utf-8")
        log.write("end", timesteps=model.num_timesteps, success_rate=final["success_rate"],
                  wall_s=round(train_wall, 3), timing=timing, policy=str(out / "policy.zip"))
        return card
    finally:
        venv.close()


def _recognizer_name(modality: str, given, loaded, model_name) -> str:
    if modality == "oracle":
        return "oracle"
    if given is None or isinstance(given, (str, os.PathLike)):
        return model_name(modality, loaded)  # name, file and hash of the navir model
    return f"custom recognizer {getattr(given, '__qualname__', type(given).__name__)} (in place of {modality})"


def _save_checkpoint(model, out: Path, algo: str, log) -> None:
    from .sb3_callbacks import save_checkpoint

    save_checkpoint(model, out / "checkpoints", algo == "sac", log)


def _record_run(out: Path, settings: TrainSettings, state: dict | None, start: int, end: int, wall: float,
                timing: dict, interrupted: bool) -> dict:
    state = dict(state or {"settings": settings.to_json(), "runs": []})
    state["runs"] = list(state["runs"]) + [{"from_timesteps": start, "to_timesteps": end, "wall_s": round(wall, 3),
                                            "interrupted": interrupted, "timing": timing,
                                            "finished_unix": round(time.time(), 3)}]
    tmp = out / "run.json.tmp"
    tmp.write_text(json.dumps(state, indent=2, default=str) + "\n", encoding="utf-8")
    os.replace(tmp, out / "run.json")
    return state


def _card(settings: TrainSettings, timesteps: int, state: dict, final: dict, results: list[dict], timing: dict,
          recognizer_name: str, command: str | None, eval_snr_db, eval_speakers: str, noise: str,
          verbs: Sequence[str], out: Path) -> dict:
    from .policy_io import OBS_LAYOUT

    snr = "clean" if eval_snr_db is None else eval_snr_db
    eval_cmd = (f"navir eval --policy sb3:{out / 'policy.zip'} --modality {settings.modality} --snr-db {snr} "
                f"--noise {noise} --speakers {eval_speakers} --verbs {','.join(verbs)} "
                f"--episodes {final['episodes']} --seed {EVAL_SEED0}")
    return {
        "format": "navir-sb3-policy", "format_version": 1,
        "algo": settings.algo, "verbs": list(settings.verbs), "modality": settings.modality,
        "recognizer": recognizer_name, "note": ORACLE_NOTE if settings.modality == "oracle" else None,
        "command": command if command is not None else shlex.join(sys.argv),
        "timesteps": timesteps,
        "wall_s_total": round(sum(r["wall_s"] for r in state["runs"]), 3),
        "runs": [{k: r[k] for k in ("from_timesteps", "to_timesteps", "wall_s", "interrupted")} for r in state["runs"]],
        "success": {**final, "condition": {"snr_db": eval_snr_db, "noise": noise, "speakers": eval_speakers,
                                           "modality": settings.modality},
                    "best_during_training": max((r["success_rate"] for r in results), default=None),
                    "equivalent_eval_command": eval_cmd},
        "decode_timing_last_run": timing,
        "training_env": {k: v for k, v in settings.to_json().items() if k not in ("algo", "hyperparameters")},
        "hyperparameters": settings.hyperparameters,
        "observation": {"layout": [[k, list(s)] for k, s in OBS_LAYOUT], "action": "ee (dx, dy, dz, dyaw, gripper)"},
        "versions": _versions(),
        "created_unix": round(time.time(), 3),
    }
