"""``train_bc``: expert rollouts, DAgger iterations and fits, then ``dataset.npz``, ``policy.zip`` and the card."""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..factory import check_model, make_env, recognizer_name, resolve_recognizer
from ..runs import JsonlLog, card_versions, training_env_kwargs
from ..seeds import EVAL_SEED0
from .augment import augment_distractors, augment_goto
from .card import card
from .checkpoint import CHECKPOINT_DIR, load_checkpoint, save_checkpoint
from .fit import deterministic_actor, fit_actor, new_model
from .rollouts import collect
from .settings import check_bc, episode_seed0

__all__ = ["train_bc"]


def train_bc(verbs: Sequence[str], out_dir: str | os.PathLike, *, modality: str = "av", episodes: int = 200,
             dagger_iters: int = 4, dagger_episodes: int = 200, beta: float = 0.0, steps: int = 4000,
             net_arch: Sequence[int] = (256, 256), batch_size: int = 256, lr: float = 1e-3,
             eval_episodes: int = 100, eval_snr_db: float | None = -10.0, eval_speakers: str = "unseen",
             snr_db=(-15.0, 0.0), noise: str = "machinery", speakers: str = "seen", seed: int = 0,
             max_steps: int | None = None, action_noise: float = 0.3, augment: int = 0, recognizer=None,
             env_kwargs: Mapping[str, Any] | None = None,
             progress: bool = True, torch_threads: int = 1, command: str | None = None, resume: bool = False) -> dict:
    """Behaviour-clone the scripted expert (+ DAgger) into a SAC actor; returns the card.

    Args:
        verbs: verbs trained on (round-robin over their commands).
        out_dir: the run folder (see :mod:`agents.bc`); must not hold a BC run already.
        modality: ``av`` / ``audio`` / ``video`` (shipped recognizer) or ``oracle`` (reference).
        episodes: expert episodes of iteration 0.
        dagger_iters, dagger_episodes, beta: DAgger iterations, their episodes, expert share per step.
        steps, net_arch, batch_size, lr: the supervised fit (gradient steps per iteration, on all data so far).
        eval_episodes, eval_snr_db, eval_speakers: the final held-out evaluation through
            :func:`agents.evaluate.evaluate` (seeds from ``agents.seeds.EVAL_SEED0``); 0 skips it.
        snr_db, noise, speakers, seed, recognizer, env_kwargs: the training condition, as in
            :func:`agents.sb3.make_training_env`.
        max_steps: cut collection episodes after this many steps (default: the env's limit).
        action_noise: Gaussian action noise on the expert's executed actions in iteration 0 (DART).
        augment: this many copies of each new goto-decoded sample, relabelled, with another
            sample's objects (:func:`agents.bc.augment_goto`), and of each pick-decoded sample with another
            sample's other objects (:func:`agents.bc.augment_distractors`); they join the fit, not ``dataset.npz``.
        progress: print one line per iteration to stderr.
        command: the command line for the card (default ``sys.argv``).
        resume: continue the cut run in ``out_dir`` after its last finished iteration (same settings);
            each finished iteration is checkpointed in ``out_dir/checkpoint/`` (:mod:`agents.bc.checkpoint`),
            and a resumed run ends with the same data and policy as an uninterrupted one.
    """
    import torch

    from .. import evaluate as ev

    settings = check_bc(verbs, out_dir, modality=modality, episodes=episodes, dagger_iters=dagger_iters,
                        dagger_episodes=dagger_episodes, beta=beta, steps=steps, net_arch=net_arch,
                        batch_size=batch_size, lr=lr, eval_episodes=eval_episodes, snr_db=snr_db, noise=noise,
                        speakers=speakers, seed=seed, max_steps=max_steps, action_noise=action_noise,
                        augment=augment, resume=resume)
    if recognizer is None:
        check_model(modality)
    torch.set_num_threads(torch_threads)
    torch.manual_seed(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = JsonlLog(out / "log.jsonl")
    rec = resolve_recognizer(modality, recognizer)
    kw = training_env_kwargs(verbs, snr_db, noise, speakers, "dense", None, env_kwargs)
    env = make_env(kw, modality, rec)
    commands = ev.episode_commands(verbs)
    rng = np.random.default_rng(seed)
    model = new_model(settings.net_arch, seed)
    t0 = time.perf_counter()
    data: dict[str, list] = {"obs": [], "act": [], "iteration": [], "episode": [], "aug_obs": [], "aug_act": []}
    iterations: list[dict] = []
    collect_s = fit_s = earlier_wall = 0.0
    if resume:
        state = load_checkpoint(out, settings, model, rng)
        data, iterations = state["data"], state["iterations"]
        collect_s, fit_s, earlier_wall = (state["timings"][k] for k in ("collect_s", "fit_s", "wall_s"))
        log.write("resume", after_iteration=len(iterations) - 1)
    else:
        log.write("start", settings=settings.to_json())
    try:
        for it in range(len(iterations), dagger_iters + 1):
            n = episodes if it == 0 else dagger_episodes
            t = time.perf_counter()
            # iteration 0: the expert acts throughout; then the learner (expert with probability beta)
            off = (it * 7) % len(commands)  # each iteration starts the round-robin elsewhere
            cmds = commands[off:] + commands[:off]
            got = collect(env, cmds, n, episode_seed0(seed, it), actor=None if it == 0 else deterministic_actor(model),
                          beta=1.0 if it == 0 else beta, rng=rng, max_steps=max_steps,
                          noise=action_noise if it == 0 else 0.0)
            c_s = time.perf_counter() - t
            collect_s += c_s
            for k in ("obs", "act"):
                data[k].append(got[k])
            data["iteration"].append(np.full(len(got["obs"]), it, np.int16))
            data["episode"].append(got["episode"])
            x, y = np.concatenate(data["obs"]), np.concatenate(data["act"])
            t = time.perf_counter()
            n_aug = 0
            if augment:
                gx, gy = augment_goto(got["obs"], got["act"], augment, rng, donors=x)
                px, py = augment_distractors(got["obs"], got["act"], augment, rng, donors=x)
                ax, ay = np.concatenate([gx, px]), np.concatenate([gy, py])
                data["aug_obs"].append(ax)
                data["aug_act"].append(ay)
                n_aug = len(ax)
                x, y = np.concatenate([x, *data["aug_obs"]]), np.concatenate([y, *data["aug_act"]])
            fit = fit_actor(model, x, y, steps=steps, batch_size=batch_size, lr=lr, seed=seed + it)
            f_s = time.perf_counter() - t
            fit_s += f_s
            row = {"iteration": it,
                   "actor": f"expert (+ action noise {action_noise})" if it == 0 else f"learner (expert share {beta})",
                   "episodes": n, "transitions": int(len(got["obs"])), "augmented": n_aug, "dataset": int(len(x)),
                   "rollout_success_rate": round(float(np.mean(got["success"])), 4),
                   "decoded_correct_rate": round(float(np.mean(got["decoded_correct"])), 4),
                   "mean_steps": round(float(np.mean(got["steps"])), 2),
                   "collect_s": round(c_s, 3), "env_steps_per_s": round(len(got["obs"]) / c_s, 1) if c_s else None,
                   "fit_s": round(f_s, 3), **fit}
            iterations.append(row)
            log.write("iteration", **row)
            save_checkpoint(out, settings, data, iterations, {"collect_s": collect_s, "fit_s": fit_s,
                                                              "wall_s": earlier_wall + time.perf_counter() - t0},
                            rng, model)
            if progress:
                print(f"bc iteration {it}: {row['actor']}, {n} episodes, success {row['rollout_success_rate']:.3f}, "
                      f"dataset {row['dataset']}, mse {fit['train_mse']:.4f}, collect {c_s:.1f} s, fit {f_s:.1f} s",
                      file=sys.stderr, flush=True)
    finally:
        env.close()
    np.savez_compressed(out / "dataset.npz", obs=np.concatenate(data["obs"]), act=np.concatenate(data["act"]),
                        iteration=np.concatenate(data["iteration"]), episode=np.concatenate(data["episode"]))
    model.save(out / "policy.zip")
    shutil.rmtree(out / CHECKPOINT_DIR, ignore_errors=True)  # dataset.npz and policy.zip hold it all now
    train_wall = earlier_wall + time.perf_counter() - t0

    final = None
    if eval_episodes:
        t = time.perf_counter()
        s = ev.evaluate(eval_episodes, modality=modality, snr_db=eval_snr_db, noise=noise, speakers=eval_speakers,
                        verbs=verbs, seed=EVAL_SEED0, progress=False, policy=f"sb3:{out / 'policy.zip'}",
                        env_kwargs={k: v for k, v in (env_kwargs or {}).items()})
        final = {"episodes": s["episodes"], "successes": s["successes"], "success_rate": s["success_rate"],
                 "command_accuracy": s["command_accuracy"], "mean_steps": s["mean_steps"], "seed0": EVAL_SEED0,
                 "wall_s": round(time.perf_counter() - t, 3),
                 "success_given_correct_decode": s.get("success_given_correct_decode"),
                 "success_given_wrong_decode": s.get("success_given_wrong_decode")}
        log.write("eval", **final)
    decoded_by = recognizer_name(modality, recognizer, rec)
    policy_card = card(settings, iterations, train_wall, collect_s, fit_s, final, decoded_by, command, eval_snr_db,
                       eval_speakers, out, card_versions(), model)
    (out / "policy.json").write_text(json.dumps(policy_card, indent=2, default=str) + "\n", encoding="utf-8")
    log.write("end", wall_s=round(train_wall, 3), policy=str(out / "policy.zip"),
              success_rate=final["success_rate"] if final else None)
    return policy_card
