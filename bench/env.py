"""Benchmark the NAVIR cell: env steps/s, IK cost, reset time, render fps. Prints JSON.

    python bench/env.py [--steps 2000] [--renders 30]

FetchPickAndPlace runs side by side only when gymnasium-robotics is installed
(its Fetch envs break on mujoco >= 3.12; a failure is reported, not raised).
The clip source is the placeholder (speech is not wired in yet), so reset
time here is the robot side only.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402


def _steps_per_second(env, steps: int, seed: int = 0) -> dict:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    resets = 0
    t = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
            resets += 1
    dt = time.perf_counter() - t
    return {"steps_per_s": round(steps / dt, 1), "steps": steps, "resets_during": resets}


def bench_navir(steps: int, renders: int) -> dict:
    from navir_env.env import NavirCellEnv

    out: dict = {}
    env = NavirCellEnv(render_mode="rgb_array")
    out["control_hz"] = round(1.0 / env.control_dt, 2)
    out["physics_substeps"] = env.n_substeps
    out["ee_random"] = _steps_per_second(env, steps)

    # IK and physics split, per control step
    env.reset(seed=1)
    ik, phys = [], []
    for _ in range(min(steps, 500)):
        a = env.action_space.sample()
        t0 = time.perf_counter()
        env.controller.step(env.data, a)
        t1 = time.perf_counter()
        mujoco.mj_step(env.model, env.data, nstep=env.n_substeps)
        t2 = time.perf_counter()
        ik.append(t1 - t0)
        phys.append(t2 - t1)
    out["ik_ms_per_step"] = {"mean": round(1e3 * float(np.mean(ik)), 3), "p95": round(1e3 * float(np.percentile(ik, 95)), 3)}
    out["physics_ms_per_step"] = round(1e3 * float(np.mean(phys)), 3)

    t = time.perf_counter()
    n = 30
    for i in range(n):
        env.reset(seed=100 + i)
    out["reset_ms_placeholder_clip"] = round(1e3 * (time.perf_counter() - t) / n, 2)
    t = time.perf_counter()
    for i in range(10):
        env.reset(seed=200 + i, options={"command": {"verb": "place", "object": "white_ball", "location": "bin"}})
    out["reset_ms_place_task"] = round(1e3 * (time.perf_counter() - t) / 10, 2)

    fps = {}
    for cam in ("front", "overhead", "wrist"):
        env.camera = cam
        env.render()  # warm-up creates the GL context
        t = time.perf_counter()
        for _ in range(renders):
            env.render()
        fps[cam] = round(renders / (time.perf_counter() - t), 1)
    out["render_fps_480"] = fps
    out["render_backend"] = env.render_backend
    env.close()

    jenv = NavirCellEnv(control="joint")
    out["joint_random"] = _steps_per_second(jenv, steps)
    jenv.close()
    return out


def bench_fetch(steps: int) -> dict:
    try:
        import gymnasium as gym
        import gymnasium_robotics  # noqa: F401
    except ImportError:
        return {"skipped": "gymnasium-robotics is not installed"}
    try:
        gym.register_envs(gymnasium_robotics)
        env = gym.make("FetchPickAndPlace-v4")
        return _steps_per_second(env, steps)
    except Exception as err:  # noqa: BLE001 - report, do not fail the benchmark
        return {"error": f"{type(err).__name__}: {err}"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--renders", type=int, default=30)
    args = ap.parse_args()
    result = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "mujoco": mujoco.__version__,
                    "MUJOCO_GL": os.environ.get("MUJOCO_GL", "")},
        "navir_cell": bench_navir(args.steps, args.renders),
        "fetch_pick_and_place": bench_fetch(args.steps),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
