"""Benchmark the scripted expert with the oracle command: success, failures, episode time, worker scaling.

    python bench/scripted.py [--episodes 500] [--speedup-episodes 100] [--snr-db -10] [--seed 0] [--policy reactive]

``--policy reactive`` measures :class:`agents.reactive.ReactiveExpert` (the feedback-law twin that
behaviour cloning learns from) instead of ``ScriptedExpert``.
Prints JSON: success rate overall and per verb, every failure with its seed
and reason, mean / p95 / max episode wall time (one worker, so one core), and
the speed-up of ``workers=2`` over ``workers=1`` on a smaller run (total wall
time of the same episodes, pool start-up included). Episodes cover the
grammar's commands round-robin (see ``agents.evaluate``). The clip is still
synthesised and mixed at reset (the oracle ignores it), so episode times
include the speech side of a reset; set ``NAVIR_CACHE`` to keep the clip cache
out of your home directory.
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--speedup-episodes", type=int, default=100, help="0 skips the workers=2 vs 1 comparison")
    p.add_argument("--snr-db", type=float, default=-10.0)
    p.add_argument("--noise", default="machinery")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jsonl", default=None, help="episode records of the main run (JSON lines)")
    p.add_argument("--progress", action="store_true")
    p.add_argument("--policy", default="scripted", choices=("scripted", "reactive"))
    args = p.parse_args(argv)

    import mujoco

    from agents.evaluate import evaluate

    common = dict(modality="oracle", snr_db=args.snr_db, noise=args.noise, speakers="unseen", policy=args.policy)
    main_run = evaluate(args.episodes, workers=1, seed=args.seed, progress=args.progress, out_jsonl=args.jsonl,
                        **common)
    out: dict = {
        "bench": f"{args.policy} expert, oracle command (reference upper bound)",
        "episodes": main_run["episodes"],
        "coverage": main_run["coverage"],
        "success_rate": main_run["success_rate"],
        "per_verb_success": {v: {"episodes": r["episodes"], "success_rate": r["success_rate"]}
                             for v, r in main_run["per_verb"].items()},
        "errors": main_run["errors"],
        "failures": [{"seed": f["seed"], "command": f["command"], "reason": f["reason"], "steps": f["steps"]}
                     for f in main_run["failures"]],
        "episode_wall_s": {"mean": main_run["mean_episode_wall_s"], "p95": main_run["p95_episode_wall_s"],
                           "max": main_run["max_episode_wall_s"]},
        "mean_steps": main_run["mean_steps"],
        "total_wall_s_workers_1": main_run["total_wall_s"],
        "snr_db": args.snr_db, "noise": args.noise, "speakers": "unseen", "seed": args.seed,
        "mujoco_version": mujoco.__version__, "python": platform.python_version(), "cpus": os.cpu_count(),
    }
    if args.speedup_episodes > 0:
        n = args.speedup_episodes
        seed = args.seed + 10_000  # fresh seeds, so the disk clip cache is not the only thing measured
        times = {}
        with tempfile.TemporaryDirectory() as tmp:
            for workers in (1, 2):
                log = Path(tmp) / f"w{workers}.jsonl"
                t = time.perf_counter()
                run = evaluate(n, workers=workers, seed=seed, progress=False, out_jsonl=log, **common)
                times[workers] = {"total_wall_s": round(time.perf_counter() - t, 3),
                                  "steady_episodes_per_s": _steady_rate(log),
                                  "success_rate": run["success_rate"],
                                  "mean_episode_wall_s": run["mean_episode_wall_s"]}
        out["scaling"] = {
            "episodes": n, "workers_1": times[1], "workers_2": times[2],
            "speedup_2_vs_1": round(times[1]["total_wall_s"] / times[2]["total_wall_s"], 2),
            "steady_speedup_2_vs_1": round(times[2]["steady_episodes_per_s"] / times[1]["steady_episodes_per_s"], 2),
            "load_average_1min": round(os.getloadavg()[0], 2),
            "note": "speedup: total wall of evaluate() incl. spawn-pool start-up; steady: completions per second "
                    "from the first to the last finished episode; the 2 cores are shared with other jobs",
        }
    print(json.dumps(out, indent=1))
    return 0


def _steady_rate(jsonl: Path) -> float:
    done = sorted(json.loads(line)["finished_unix"] for line in jsonl.read_text().splitlines())
    return round((len(done) - 1) / max(done[-1] - done[0], 1e-9), 3)


if __name__ == "__main__":
    sys.exit(main())
