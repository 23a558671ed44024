"""Benchmark the NAVIR cell: env steps/s, IK cost, reset time, render fps. Prints JSON.

    python bench/env.py [--steps 2000] [--renders 30] [--fetch-python PYTHON]

FetchPickAndPlace runs side by side in the same run when gymnasium-robotics is
importable.  Its Fetch envs break on mujoco >= 3.12, so it usually lives in a
venv of its own; ``--fetch-python`` runs the Fetch half under that
interpreter::

    python -m venv /tmp/fetchenv && /tmp/fetchenv/bin/pip install gymnasium-robotics "mujoco<3.12"
    python bench/env.py --fetch-python /tmp/fetchenv/bin/python

Both report ``sim_seconds_per_s`` (simulated time per wall second) besides
steps/s, since the two envs step physics at different control rates
(Fetch: 20 substeps of 2 ms; NavirCell: 25 substeps of 2 ms).

Reset time is measured three ways: a fresh synthesis (empty clip cache), a
clip read from the disk cache (new process-level memory), and a clip already
in memory.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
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
    control_dt = env.unwrapped.dt
    return {"steps_per_s": round(steps / dt, 1), "sim_seconds_per_s": round(steps * control_dt / dt, 1),
            "steps": steps, "resets_during": resets}


def bench_navir(steps: int, renders: int) -> dict:
    from navir_env.env import NavirCellEnv

    out: dict = {}
    env = NavirCellEnv(render_mode="rgb_array")
    out["control_hz"] = round(1.0 / env.dt, 2)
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
    out["ik_ms_per_step"] = {"mean": round(1e3 * float(np.mean(ik)), 3),
                             "p95": round(1e3 * float(np.percentile(ik, 95)), 3)}
    out["physics_ms_per_step"] = round(1e3 * float(np.mean(phys)), 3)

    out.update(_reset_times())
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


def _reset_times(n: int = 20) -> dict:
    from navir_env.env import NavirCellEnv

    with tempfile.TemporaryDirectory() as cache:
        env = NavirCellEnv(snr_db=-10.0, cache_dir=cache)
        t = time.perf_counter()
        for i in range(n):
            env.reset(seed=100 + i)  # every episode a new (speaker, sentence): synthesis
        fresh = (time.perf_counter() - t) / n
        t = time.perf_counter()
        for i in range(n):
            env.reset(seed=100 + i)  # same clips, now in the operator's memory
        memory = (time.perf_counter() - t) / n
        env2 = NavirCellEnv(snr_db=-10.0, cache_dir=cache)
        t = time.perf_counter()
        for i in range(n):
            env2.reset(seed=100 + i)  # a new env: clean clips come back from the disk cache
        disk = (time.perf_counter() - t) / n
    return {"reset_ms_fresh_synthesis": round(1e3 * fresh, 2), "reset_ms_disk_cached_clip": round(1e3 * disk, 2),
            "reset_ms_memory_cached_clip": round(1e3 * memory, 2)}


def bench_fetch(steps: int, python: str | None = None) -> dict:
    if python:
        code = (f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
                f"import json, env as b; print(json.dumps(b.bench_fetch({steps})))")
        proc = subprocess.run([python, "-c", code], capture_output=True, text=True)
        if proc.returncode != 0:
            return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed"}
        return json.loads(proc.stdout.strip().splitlines()[-1])
    try:
        import gymnasium as gym
        import gymnasium_robotics  # noqa: F401
    except ImportError:
        return {"skipped": "gymnasium-robotics is not installed"}
    try:
        gym.register_envs(gymnasium_robotics)
        import mujoco as fetch_mujoco

        env = gym.make("FetchPickAndPlace-v4")
        return {**_steps_per_second(env, steps), "mujoco": fetch_mujoco.__version__,
                "physics_substeps": int(env.unwrapped.n_substeps)}
    except Exception as err:  # noqa: BLE001 - report, do not fail the benchmark
        return {"error": f"{type(err).__name__}: {err}"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--renders", type=int, default=30)
    ap.add_argument("--fetch-python", default=None, help="interpreter of a venv with gymnasium-robotics")
    args = ap.parse_args()
    result = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "mujoco": mujoco.__version__,
                    "MUJOCO_GL": os.environ.get("MUJOCO_GL", "")},
        "navir_cell": bench_navir(args.steps, args.renders),
        "fetch_pick_and_place": bench_fetch(args.steps, args.fetch_python),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
