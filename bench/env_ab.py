"""A/B timing of NavirCell-v0: a baseline tree's ``navir_env`` against this checkout's, interleaved, beside Fetch.

    git archive <baseline-commit> navir_env | tar -x -C /tmp/navir_base
    python bench/env_ab.py --baseline /tmp/navir_base [--rounds 5] [--steps 2000] [--fetch-python PYTHON]

Every round runs three fresh processes one after the other: the baseline, this
tree, and Fetch (``bench/env.py``'s measurements: ``gym.make`` envs, seeded random
actions, steps timed apart from resets, ``env.render()`` of the front camera at
480 x 480), so a change of machine load hits all three alike. Prints JSON: the
median of each figure per side, the current tree over the baseline and over Fetch,
the machine's 1-minute load average before every round, and each round.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from env import median_tree  # bench/env.py: this script's folder is on sys.path

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent


def measure(steps: int, renders: int) -> dict:
    """One side's figures, in this process (``navir_env`` is whichever tree ``sys.path`` finds first)."""
    import gymnasium as gym
    from env import render_fps, steps_per_second
    from env_profile import profile_steps

    import navir_env

    out: dict = {"tree": str(Path(navir_env.__file__).resolve().parents[1])}
    for control in ("ee", "joint"):
        env = gym.make("NavirCell-v0", control=control, render_mode="rgb_array")
        out[control] = steps_per_second(env, steps)
        if control == "ee":
            out["render_fps_480_front"] = render_fps(env, renders)
        env.close()
        p = profile_steps(control, steps)
        out[control].update(step_over_physics=p["step_over_physics"], physics_ms=p["parts_ms"]["physics (mj_step)"],
                            profiled_step_ms=p["step_ms"])
    return out


def _run(python: str, tree: Path | None, steps: int, renders: int, fetch: bool) -> dict:
    if fetch:
        code = (f"import sys, json; sys.path.insert(0, {str(BENCH)!r}); import env as b; "
                f"print(json.dumps(b.bench_fetch({steps}, {renders})))")
    else:
        code = (f"import sys, json; sys.path.insert(0, {str(tree)!r}); sys.path.insert(1, {str(BENCH)!r}); "
                f"import env_ab; print(json.dumps(env_ab.measure({steps}, {renders})))")
    proc = subprocess.run([python, "-c", code], capture_output=True, text=True, cwd=str(ROOT))
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, required=True, help="a tree holding the baseline's navir_env/")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--renders", type=int, default=30)
    ap.add_argument("--fetch-python", default=None, help="interpreter of a venv with gymnasium-robotics")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if not (args.baseline / "navir_env" / "env.py").is_file():
        ap.error(f"{args.baseline} holds no navir_env/env.py")
    rounds = []
    for _ in range(args.rounds):
        r = {"load_average_1min": round(os.getloadavg()[0], 2)}
        r["baseline"] = _run(sys.executable, args.baseline.resolve(), args.steps, args.renders, False)
        r["current"] = _run(sys.executable, ROOT, args.steps, args.renders, False)
        if args.fetch_python:
            r["fetch"] = _run(args.fetch_python, None, args.steps, args.renders, True)
        rounds.append(r)
        print(json.dumps(r), file=sys.stderr)
    med = median_tree(rounds)
    cur, base = med["current"], med["baseline"]
    result = {"median": med, "load_average_1min": [r["load_average_1min"] for r in rounds],
              "current_over_baseline": {
                  "ee_sim_seconds_per_s": round(cur["ee"]["sim_seconds_per_s"] / base["ee"]["sim_seconds_per_s"], 3),
                  "joint_sim_seconds_per_s": round(cur["joint"]["sim_seconds_per_s"]
                                                   / base["joint"]["sim_seconds_per_s"], 3),
                  "render_fps_480_front": round(cur["render_fps_480_front"] / base["render_fps_480_front"], 3)}}
    if "fetch" in med and "sim_seconds_per_s" in med["fetch"]:
        f = med["fetch"]
        result["over_fetch"] = {side: {
            "ee_sim_seconds_per_s": round(med[side]["ee"]["sim_seconds_per_s"] / f["sim_seconds_per_s"], 3),
            "ee_sim_seconds_per_s_with_resets": round(med[side]["ee"]["sim_seconds_per_s_with_resets"]
                                                      / f["sim_seconds_per_s_with_resets"], 3),
            "render_fps_480_front": round(med[side]["render_fps_480_front"] / f["render_fps_480"], 3)}
            for side in ("baseline", "current")}
    result["rounds"] = rounds
    text = json.dumps(result, indent=1)
    if args.json:
        args.json.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
