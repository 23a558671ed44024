"""Benchmark the NAVIR cell beside FetchPickAndPlace: simulated time per wall second, step split, resets, render fps.

    python bench/env.py [--steps 2000] [--renders 30] [--rounds 3] [--fetch-python PYTHON] [--json out.json]

Both envs come from ``gym.make`` with its default wrappers (TimeLimit,
OrderEnforcing, PassiveEnvChecker) and take seeded uniform random actions. Fetch
runs side by side in the same run when gymnasium-robotics is importable. Its Fetch
envs break on mujoco >= 3.12, so it usually lives in a venv of its own;
``--fetch-python`` runs the Fetch half under that interpreter::

    python -m venv /tmp/fetchenv && /tmp/fetchenv/bin/pip install gymnasium-robotics "mujoco<3.12"
    python bench/env.py --fetch-python /tmp/fetchenv/bin/python

The run is ``--rounds`` rounds, NavirCell then Fetch in each, so a change of machine
load hits both; every figure is the median over the rounds (``rounds`` keeps each).

``sim_seconds_per_s`` is simulated time per wall second over the ``env.step`` calls
alone (the two envs step physics at different control rates: Fetch 20 substeps of
2 ms, NavirCell 25 substeps of 2 ms); ``sim_seconds_per_s_with_resets`` also counts
the resets the time limit forces (Fetch every 50 steps, NavirCell every 300), each
episode's clip already in the operator's memory (an untimed pass over the same
seeds fills it). ``profile`` splits a NavirCell step (``bench/env_profile.py``):
``step_over_physics`` is the step's time over the ``mj_step`` time of the same step.

Reset time is measured three ways: a fresh synthesis (empty clip cache), a clip
read from the disk cache (new process-level memory), and a clip already in memory.
Rendering is ``env.render()`` at 480 x 480: NavirCell's three cameras, Fetch's
default view.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if importlib.util.find_spec("navir_env") is None:  # not installed: this checkout (an A/B run sets its own tree)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(1, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402


def _episodes(env, steps: int, seed: int) -> tuple[float, float, int]:
    """(seconds in env.step, seconds in all, resets) over ``steps`` seeded random actions from reset(seed)."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    resets, stepping = 0, 0.0
    start = time.perf_counter()
    for a in actions:
        t = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(a)
        stepping += time.perf_counter() - t
        if terminated or truncated:
            env.reset()
            resets += 1
    return stepping, time.perf_counter() - start, resets


def steps_per_second(env, steps: int, seed: int = 0) -> dict:
    _episodes(env, steps, seed)  # warm-up over the same seeds: caches, first-call checks, clips in memory
    stepping, total, resets = _episodes(env, steps, seed)
    control_dt = env.unwrapped.dt
    return {"steps_per_s": round(steps / stepping, 1), "sim_seconds_per_s": round(steps * control_dt / stepping, 1),
            "sim_seconds_per_s_with_resets": round(steps * control_dt / total, 1),
            "ms_per_step": round(1e3 * stepping / steps, 4), "steps": steps, "resets_during": resets}


def render_fps(env, renders: int) -> float:
    env.render()  # warm-up creates the GL context
    t = time.perf_counter()
    for _ in range(renders):
        env.render()
    return round(renders / (time.perf_counter() - t), 1)


def bench_navir(steps: int, renders: int) -> dict:
    import gymnasium as gym
    import mujoco
    from env_profile import profile_steps

    import navir_env  # noqa: F401  (registers NavirCell-v0)

    out: dict = {}
    env = gym.make("NavirCell-v0", render_mode="rgb_array")
    base = env.unwrapped
    out["control_hz"] = round(1.0 / base.dt, 2)
    out["physics_substeps"] = base.n_substeps
    out["ee_random"] = steps_per_second(env, steps)

    # IK and physics split, per control step
    env.reset(seed=1)
    ik, phys = [], []
    for _ in range(min(steps, 500)):
        a = env.action_space.sample()
        t0 = time.perf_counter()
        base.controller.step(base.data, a)
        t1 = time.perf_counter()
        mujoco.mj_step(base.model, base.data, nstep=base.n_substeps)
        t2 = time.perf_counter()
        ik.append(t1 - t0)
        phys.append(t2 - t1)
    out["ik_ms_per_step"] = {"mean": round(1e3 * float(np.mean(ik)), 4),
                             "p95": round(1e3 * float(np.percentile(ik, 95)), 4)}
    out["physics_ms_per_step"] = round(1e3 * float(np.mean(phys)), 4)

    fps = {}
    for cam in ("front", "overhead", "wrist"):
        base.camera = cam
        fps[cam] = render_fps(env, renders)
    out["render_fps_480"] = fps
    out["render_backend"] = base.render_backend
    env.close()

    jenv = gym.make("NavirCell-v0", control="joint")
    out["joint_random"] = steps_per_second(jenv, steps)
    jenv.close()
    out["profile"] = {p["control"]: {k: p[k] for k in ("step_ms", "parts_ms", "physics_floor_ms", "step_over_physics",
                                                       "overhead_over_physics", "physics_share")}
                      for p in (profile_steps(c, steps) for c in ("ee", "joint"))}
    return out


def bench_resets(n: int = 20) -> dict:
    """Reset time with a fresh synthesis, a disk-cached clip and a memory-cached clip (snr -10 dB machinery)."""
    import gymnasium as gym

    import navir_env  # noqa: F401

    with tempfile.TemporaryDirectory() as cache:
        env = gym.make("NavirCell-v0", snr_db=-10.0, cache_dir=cache)
        env.reset(seed=0)
        t = time.perf_counter()
        for i in range(n):
            env.reset(seed=100 + i)  # every episode a new (speaker, sentence): synthesis
        fresh = (time.perf_counter() - t) / n
        t = time.perf_counter()
        for i in range(n):
            env.reset(seed=100 + i)  # same clips, now in the operator's memory
        memory = (time.perf_counter() - t) / n
        env2 = gym.make("NavirCell-v0", snr_db=-10.0, cache_dir=cache)
        env2.reset(seed=0)
        t = time.perf_counter()
        for i in range(n):
            env2.reset(seed=100 + i)  # a new env: clean clips come back from the disk cache
        disk = (time.perf_counter() - t) / n
        t = time.perf_counter()
        for i in range(10):
            env2.reset(seed=200 + i, options={"command": {"verb": "place", "object": "white_ball", "location": "bin"}})
        place = (time.perf_counter() - t) / 10
    return {"reset_ms_fresh_synthesis": round(1e3 * fresh, 2), "reset_ms_disk_cached_clip": round(1e3 * disk, 2),
            "reset_ms_memory_cached_clip": round(1e3 * memory, 2), "reset_ms_place_task": round(1e3 * place, 2)}


def bench_fetch(steps: int, renders: int = 30, python: str | None = None) -> dict:
    if python:
        code = (f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
                f"import json, env as b; print(json.dumps(b.bench_fetch({steps}, {renders})))")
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

        env = gym.make("FetchPickAndPlace-v4", render_mode="rgb_array", width=480, height=480)
        out = {**steps_per_second(env, steps), "mujoco": fetch_mujoco.__version__,
               "physics_substeps": int(env.unwrapped.n_substeps)}
        out["render_fps_480"] = render_fps(env, renders)
        env.close()
        return out
    except Exception as err:  # noqa: BLE001 - report, do not fail the benchmark
        return {"error": f"{type(err).__name__}: {err}"}


def median_tree(rounds: list):
    """The element-wise median of a list of equally shaped JSON trees (numbers only; the rest from round 0)."""
    first = rounds[0]
    if isinstance(first, dict):
        return {k: median_tree([r[k] for r in rounds if isinstance(r, dict) and k in r]) for k in first}
    if isinstance(first, (int, float)) and not isinstance(first, bool):
        return round(float(np.median(rounds)), 4)
    return first


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--renders", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--fetch-python", default=None, help="interpreter of a venv with gymnasium-robotics")
    ap.add_argument("--json", type=Path, default=None, help="also write the result here")
    args = ap.parse_args()
    import mujoco

    load = [round(os.getloadavg()[0], 2)]
    rounds = []
    for _ in range(args.rounds):
        navir = bench_navir(args.steps, args.renders)
        fetch = bench_fetch(args.steps, args.renders, args.fetch_python)
        rounds.append({"navir_cell": navir, "fetch_pick_and_place": fetch})
        load.append(round(os.getloadavg()[0], 2))
    result = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "mujoco": mujoco.__version__,
                    "MUJOCO_GL": os.environ.get("MUJOCO_GL", ""), "load_average_1min": load},
        **median_tree(rounds),
        "resets": bench_resets(),
        "rounds": rounds,
    }
    navir, fetch = result["navir_cell"], result["fetch_pick_and_place"]
    if "sim_seconds_per_s" in fetch:
        result["navir_over_fetch"] = {
            "sim_seconds_per_s": round(navir["ee_random"]["sim_seconds_per_s"] / fetch["sim_seconds_per_s"], 3),
            "sim_seconds_per_s_with_resets": round(navir["ee_random"]["sim_seconds_per_s_with_resets"]
                                                   / fetch["sim_seconds_per_s_with_resets"], 3),
            "render_fps_480_front": round(navir["render_fps_480"]["front"] / fetch["render_fps_480"], 3),
        }
    text = json.dumps(result, indent=2)
    if args.json:
        args.json.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
