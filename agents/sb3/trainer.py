"""``train``: an SB3 SAC / PPO run from its settings to ``policy.zip`` and its card (see :mod:`agents.sb3`)."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from navir_avsr.runtime.workers import Terminated

from ..factory import RecognizerSpec, check_model, make_env, recognizer_name, resolve_recognizer
from ..runs import ORACLE_NOTE, JsonlLog, training_env_kwargs
from ..seeds import EVAL_SEED0, training_seed
from ..timing import time_shares
from .card import card
from .config import DEFAULT_SNR_DB, check_run, default_hyperparameters
from .envs import make_training_env
from .run_folder import latest_checkpoint, record_run

__all__ = ["train"]


def train(algo: str, verbs: Sequence[str], timesteps: int, envs: int, out_dir: str | os.PathLike, *,
          modality: str = "av", resume: bool = False, eval_freq: int = 10_000, eval_episodes: int = 20,
          eval_snr_db: float | None = -10.0, eval_speakers: str = "unseen", checkpoint_freq: int = 20_000,
          log_freq: int = 2_000, snr_db=DEFAULT_SNR_DB, noise: str = "machinery", speakers: str = "seen",
          reward_type: str = "dense", seed: int = 0, vec: str = "auto", progress: bool = True,
          algo_kwargs: Mapping[str, Any] | None = None, recognizer: RecognizerSpec = None,
          max_episode_steps: int | None = None, env_kwargs: Mapping[str, Any] | None = None,
          torch_threads: int = 1, command: str | None = None) -> dict:
    """Train (or resume) a SAC / PPO policy on decoded commands; returns the final card.

    Args:
        algo: ``sac`` or ``ppo``.
        verbs: the verbs trained on (commands drawn uniformly over them).
        timesteps: total env steps of the run (a resumed run trains on up to this total).
        envs: number of parallel envs.
        out_dir: the run folder (see :mod:`agents.sb3`).
        modality: ``av`` / ``audio`` / ``video`` (shipped recognizer) or ``oracle`` (reference).
        resume: continue the newest checkpoint in ``out_dir`` (settings must match).
        eval_freq, eval_episodes: held-out evaluation every ``eval_freq`` env steps (0 = only
            at the end) over ``eval_episodes`` episodes; seeds from :data:`agents.seeds.EVAL_SEED0`.
        eval_snr_db, eval_speakers: the evaluation condition (default -10 dB, unseen speakers).
        checkpoint_freq, log_freq: env steps between checkpoints / JSONL progress lines.
        snr_db, noise, speakers, reward_type, seed, vec, recognizer, max_episode_steps,
            env_kwargs: see :func:`agents.sb3.make_training_env`.
        progress: draw a tqdm bar.
        algo_kwargs: overrides of :func:`agents.sb3.default_hyperparameters`.
        torch_threads: torch threads of the learner process.
        command: the command line to record in the card (default: ``sys.argv``).

    Returns:
        The card written to ``out_dir/policy.json``.

    Raises:
        ValueError: bad settings, an occupied ``out_dir`` without ``resume``, or a
            resume with different settings, all before any env starts.
        KeyboardInterrupt, navir_avsr.runtime.workers.Terminated: the run was stopped (Ctrl-C, or SIGTERM under
            :func:`~navir_avsr.runtime.workers.exit_on_sigterm`); a checkpoint and ``run.json`` were saved
            first, so ``resume=True`` continues from where it stopped.
    """
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import configure

    from ..evaluate import episode_commands
    from .callbacks import Checkpoints, HeldOutEval, TqdmProgress, TrainLog, vec_timing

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
    eval_recognizer = resolve_recognizer(modality, recognizer)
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

        eval_kwargs = training_env_kwargs(verbs, eval_snr_db, noise, eval_speakers, reward_type, max_episode_steps,
                                          env_kwargs)
        results: list[dict] = []
        evaluator = HeldOutEval(lambda: make_env(eval_kwargs, modality, eval_recognizer), commands,
                                eval_episodes, EVAL_SEED0, eval_freq or 10 ** 18, log, out / "best.zip",
                                on_result=results.append)
        callbacks = [TqdmProgress(timesteps, progress), TrainLog(log, log_freq, t_start),
                     Checkpoints(max(checkpoint_freq // envs, 1), out / "checkpoints", algo == "sac", log)]
        if eval_freq:
            callbacks.append(evaluator)
        stopped: BaseException | None = None
        t_learn = time.perf_counter()  # time shares are of the learning loop, not of env start-up
        try:
            remaining = timesteps - model.num_timesteps
            if remaining > 0:
                model.learn(remaining, callback=CallbackList(callbacks), reset_num_timesteps=False,
                            log_interval=1 if algo == "ppo" else 10)
        except (KeyboardInterrupt, Terminated) as exc:  # Ctrl-C, or SIGTERM under navir's exit_on_sigterm
            stopped = exc
        # Always, even if the callback saved this step: SB3 calls callbacks before it stores the
        # step's transition, so the callback's replay buffer lacks the last one.
        _save_checkpoint(model, out, algo, log)
        train_wall = time.perf_counter() - t_start
        try:
            timing = time_shares(vec_timing(venv), time.perf_counter() - t_learn, envs, subproc)
            timing["setup_s"] = round(t_learn - t_start, 3)
        except Exception as exc:  # noqa: BLE001 - e.g. env processes already stopped by Ctrl-C
            timing = {"error": f"{type(exc).__name__}: {exc}", "wall_s": round(train_wall, 3)}
        if stopped is not None:  # checkpointed and recorded, so --resume continues from here
            record_run(out, settings, state, start_steps, model.num_timesteps, train_wall, timing, True)
            log.write("interrupted", timesteps=model.num_timesteps, wall_s=round(train_wall, 3),
                      by="SIGTERM" if isinstance(stopped, Terminated) else "Ctrl-C")
            raise stopped
        if getattr(evaluator, "model", None) is None:
            evaluator.init_callback(model)
        # The card's figure is measured on the final weights (the callback may just have done it).
        final = results[-1] if results and results[-1]["timesteps"] == model.num_timesteps else evaluator.evaluate()
        evaluator.close()
        state = record_run(out, settings, state, start_steps, model.num_timesteps, train_wall, timing, False)
        model.save(out / "policy.zip")
        decoded_by = recognizer_name(modality, recognizer, eval_recognizer)
        policy_card = card(settings, model.num_timesteps, state, final, results, timing, decoded_by, command,
                           eval_snr_db, eval_speakers, noise, verbs, out)
        (out / "policy.json").write_text(json.dumps(policy_card, indent=2, default=str) + "\n", encoding="utf-8")
        log.write("end", timesteps=model.num_timesteps, success_rate=final["success_rate"],
                  wall_s=round(train_wall, 3), timing=timing, policy=str(out / "policy.zip"))
        return policy_card
    finally:
        venv.close()


def _save_checkpoint(model, out: Path, algo: str, log) -> None:
    from .callbacks import save_checkpoint

    save_checkpoint(model, out / "checkpoints", algo == "sac", log)


def _tensorboard_available() -> bool:
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        return False
    return True
