"""Backend bench: one closed-loop evaluation on the local backend and on Ray, with 1 and 2 workers.

    python bench/backends.py [--episodes 500] [--modality av] [--snr-db -10] [--workers 1,2]
                             [--backends local,ray] [--address HOST:PORT] [--seed 0] [--out DIR]

For each (backend, workers) pair, in that order, runs ``agents.evaluate.evaluate`` on a fresh backend
(``ray`` without ``--address`` starts a private single-machine cluster with that many CPUs in the
background while the run checks its inputs, as ``navir eval --backend ray`` does) and measures:

- ``total_s``: the whole run as a user waits for it, backend start-up (cluster, workers) and
  model loading included, and its throughput ``episodes_per_s``;
- ``steady_episodes_per_s``: episodes per second between the 10th and the last finished episode
  (from the records' ``finished_unix``), which is what a long run converges to;
- ``first_episode_s``: from the backend's creation to the first finished episode (cluster start-up,
  workers starting, model loading).

Every run's episode records (timings aside) must equal the first run's: ``identical`` says whether they
do. Prints one JSON object; the target of issue 12 is Ray within 15 % of the local backend's
throughput on a 500-episode evaluation (``ratio_vs_local``: Ray's episodes per second over local's,
same worker count). Run it on an idle machine; each run's episodes file stays in ``--out``.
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

_TIMING = ("wall_s", "env_build_s", "finished_unix", "run")


def _records(path: Path) -> list[dict]:
    recs = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]
    return sorted(({k: v for k, v in r.items() if k not in _TIMING} for r in recs), key=lambda r: r["index"])


def _steady(path: Path, skip: int = 10) -> float | None:
    t = sorted(json.loads(line)["finished_unix"] for line in path.read_text(encoding="utf-8").splitlines())
    if len(t) <= skip + 1 or t[-1] <= t[skip]:
        return None
    return round((len(t) - 1 - skip) / (t[-1] - t[skip]), 3)


def _first(path: Path, t0_unix: float) -> float:
    t = min(json.loads(line)["finished_unix"] for line in path.read_text(encoding="utf-8").splitlines())
    return round(t - t0_unix, 2)


def run_one(backend_name: str, workers: int, args: argparse.Namespace, out: Path) -> dict:
    from agents import evaluate as ev
    from navir_avsr.runtime.backends import make_backend

    path = out / f"{backend_name}_w{workers}.jsonl"
    t0, t0_unix = time.perf_counter(), time.time()
    backend = make_backend(backend_name, workers=workers, address=args.address if backend_name == "ray" else None,
                           preload=("agents.evaluate",))
    try:
        if backend_name == "ray":
            backend.start(wait=False)  # as navir eval --backend ray does
        s = ev.evaluate(args.episodes, modality=args.modality, snr_db=args.snr_db, seed=args.seed, progress=False,
                        out_jsonl=path, backend=backend)
    finally:
        backend.close()
    total = time.perf_counter() - t0
    return {"backend": backend_name, "workers": workers, "episodes": s["episodes"], "errors": s["errors"],
            "success_rate": s["success_rate"], "command_accuracy": s["command_accuracy"],
            "first_episode_s": _first(path, t0_unix), "total_s": round(total, 2),
            "episodes_per_s": round(s["episodes"] / total, 3), "steady_episodes_per_s": _steady(path),
            "jsonl": str(path)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--modality", default="av")
    p.add_argument("--snr-db", type=float, default=-10.0)
    p.add_argument("--workers", default="1,2", help="comma list of worker counts (default 1,2)")
    p.add_argument("--backends", default="local,ray", help="comma list (default local,ray)")
    p.add_argument("--address", default=None, help="a running Ray cluster to use instead of a private one")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="folder for the episodes files (default: a temporary one)")
    args = p.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="navir-bench-backends-"))
    out.mkdir(parents=True, exist_ok=True)
    workers = [int(w) for w in args.workers.split(",")]
    backends = args.backends.split(",")

    import mujoco

    import navir_avsr

    runs, first = [], None
    for w in workers:
        for b in backends:
            r = run_one(b, w, args, out)
            recs = _records(Path(r["jsonl"]))
            first = recs if first is None else first
            r["identical"] = recs == first
            runs.append(r)
            print(json.dumps(r), file=sys.stderr, flush=True)
    for r in runs:
        local = next((x for x in runs if x["backend"] == "local" and x["workers"] == r["workers"]), None)
        if local is not None and r is not local:
            r["ratio_vs_local"] = round(r["episodes_per_s"] / local["episodes_per_s"], 3)
            if r["steady_episodes_per_s"] and local["steady_episodes_per_s"]:
                r["steady_ratio_vs_local"] = round(r["steady_episodes_per_s"] / local["steady_episodes_per_s"], 3)
    try:
        import ray

        ray_version = ray.__version__
    except ImportError:
        ray_version = None
    print(json.dumps({"runs": runs, "episodes": args.episodes, "modality": args.modality, "snr_db": args.snr_db,
                      "seed": args.seed, "navir": navir_avsr.__version__, "mujoco": mujoco.__version__,
                      "ray": ray_version, "python": platform.python_version(), "cpus": os.cpu_count()}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
