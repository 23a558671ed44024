"""Benchmark SB3 training throughput on NavirCell-v0 against raw env stepping, and the recognizer's share.

    python bench/sb3.py [--envs 1,2] [--steps 400] [--recognizer untrained-av|oracle] [--verbs goto]
                        [--torch-threads 1] [--sac-gradient-steps N]

For each K in ``--envs`` it builds the training VecEnv of :mod:`agents.sb3`
(DummyVecEnv for K = 1, one process per env otherwise) and measures, on that
same VecEnv: raw stepping with random actions, SAC learning (default
hyperparameters, timed after ``learning_starts`` so gradient steps are
included) and PPO learning (rollouts and updates), each as env steps per
second of wall time, together with the time spent inside the recognizer and
in resets. ``untrained-av`` decodes every reset with a randomly initialised
full-size NAVIR audio-visual model (the shipped model's architecture and
decoder: the same cost, not its accuracy), so it runs before the shipped model
exists. Prints JSON. Rates depend on what else loads the CPU; the load average
is printed with them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _untrained_av(folder: str) -> str:
    import torch

    from navir_avsr.model.decode import Vocab
    from navir_avsr.model.features import FeatureConfig
    from navir_avsr.model.modelio import save_model_file
    from navir_avsr.model.nn.navir import NavirAVSR
    from navir_avsr.training.trainer import model_config

    torch.manual_seed(0)
    m = NavirAVSR(len(Vocab()), "av")  # the paper's NAVIR configuration, weights untrained
    return str(save_model_file(Path(folder) / "untrained_av.pt", m, model_config(m, FeatureConfig(), None)))


def _delta(after: dict, before: dict) -> dict:
    return {k: after[k] - before[k] for k in after}


def _shares(t: dict, wall: float, k: int, subproc: bool) -> dict:
    per = k if subproc else 1  # envs in their own processes overlap on the wall clock
    return {"decode_share_of_wall": round(t["decode_s"] / per / wall, 4),
            "reset_share_of_wall": round(t["reset_s"] / per / wall, 4),
            "env_step_share_of_wall": round(t["step_s"] / per / wall, 4),
            "resets": t["resets"], "decode_calls": t["decode_calls"],
            "ms_per_decode": round(1000 * t["decode_s"] / t["decode_calls"], 2) if t["decode_calls"] else None}


def _measure(venv, k: int, steps: int, run) -> dict:
    from agents.sb3.callbacks import vec_timing

    before = vec_timing(venv)
    t = time.perf_counter()
    run()
    wall = time.perf_counter() - t
    d = _delta(vec_timing(venv), before)
    subproc = type(venv).__name__ == "SubprocVecEnv"
    return {"env_steps": d["steps"], "wall_s": round(wall, 3), "env_steps_per_s": round(d["steps"] / wall, 1),
            **_shares(d, wall, k, subproc)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", default="1,2", help="comma list of K (default 1,2)")
    p.add_argument("--steps", type=int, default=400, help="env steps per measurement (default 400)")
    p.add_argument("--recognizer", default="untrained-av", choices=("untrained-av", "oracle"))
    p.add_argument("--verbs", default="goto")
    p.add_argument("--max-episode-steps", type=int, default=100,
                   help="episode length cap, so a short run sees several resets (default 100; the env's is 300)")
    p.add_argument("--algos", default="sac,ppo")
    p.add_argument("--torch-threads", type=int, default=1,
                   help="torch threads of the learner (default 1, as navir train-policy)")
    p.add_argument("--sac-gradient-steps", type=int, default=None,
                   help="override SAC's gradient_steps (default: agents.sb3's, -1 = one per transition)")
    args = p.parse_args(argv)

    import numpy as np
    import stable_baselines3
    import torch
    from stable_baselines3 import PPO, SAC

    from agents import sb3

    torch.set_num_threads(args.torch_threads)
    verbs = args.verbs.split(",")
    out: dict = {"bench": "SB3 training throughput vs raw env stepping (env steps per second of wall time)",
                 "recognizer": args.recognizer, "verbs": verbs, "steps_per_measurement": args.steps,
                 "max_episode_steps": args.max_episode_steps, "snr_db": list(sb3.DEFAULT_SNR_DB),
                 "load_average_before": [round(x, 2) for x in os.getloadavg()], "cpus": os.cpu_count(),
                 "torch_threads_learner": args.torch_threads, "results": {}}
    with tempfile.TemporaryDirectory() as tmp:
        if args.recognizer == "oracle":
            modality, recognizer = "oracle", None
        else:
            modality, recognizer = "av", _untrained_av(tmp)
        for k in [int(x) for x in args.envs.split(",")]:
            t0 = time.perf_counter()
            venv = sb3.make_training_env(verbs, modality=modality, recognizer=recognizer, n_envs=k, seed=0,
                                         max_episode_steps=args.max_episode_steps)
            row: dict = {"vec": type(venv).__name__, "setup_s": None}
            try:
                venv.reset()
                row["setup_s"] = round(time.perf_counter() - t0, 2)
                rng = np.random.default_rng(0)

                def raw():
                    for _ in range(max(1, args.steps // k)):
                        venv.step(rng.uniform(-1, 1, (k, 5)).astype(np.float32))

                row["raw_random_actions"] = _measure(venv, k, args.steps, raw)
                for algo in args.algos.split(","):
                    hp = sb3.default_hyperparameters(algo, k)
                    if algo == "sac":
                        hp.update(learning_starts=100, buffer_size=20_000)
                        if args.sac_gradient_steps is not None:
                            hp["gradient_steps"] = args.sac_gradient_steps
                        model = SAC("MlpPolicy", venv, seed=0, device="cpu", **hp)
                        model.learn(hp["learning_starts"] + k)  # fill past learning_starts: gradient steps from here

                        def run(m=model):
                            return m.learn(args.steps, reset_num_timesteps=False)
                    else:
                        hp.update(n_steps=max(64, args.steps // (2 * k)))
                        rollout = hp["n_steps"] * k  # a minibatch size that divides the rollout, at most 64
                        hp["batch_size"] = max(d for d in range(1, 65) if rollout % d == 0)
                        model = PPO("MlpPolicy", venv, seed=0, device="cpu", **hp)

                        def run(m=model):
                            return m.learn(args.steps)
                    row[f"{algo}_learn"] = {**_measure(venv, k, args.steps, run),
                                            "hyperparameters": {kk: v for kk, v in hp.items() if kk != "policy_kwargs"}}
                    raw_rate = row["raw_random_actions"]["env_steps_per_s"]
                    row[f"{algo}_learn"]["fraction_of_raw_rate"] = round(
                        row[f"{algo}_learn"]["env_steps_per_s"] / raw_rate, 3)
            finally:
                venv.close()
            out["results"][f"envs_{k}"] = row
    out["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    out["versions"] = {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
                       "python": platform.python_version()}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
