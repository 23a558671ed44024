"""Soak bench: memory and errors of many closed-loop episodes in one process, in-process and with workers.

    python bench/soak.py --episodes 10000 [--workers 1,2] [--every 500] [--warmup 0] [--snr-db -10]
                         [--noise machinery] [--modality oracle] [--seed 0]

Runs episodes of the scripted expert through :func:`agents.evaluate.run_episode`, the episode
``navir eval`` runs, with distinct seeds (episode ``i``: seed ``seed + i``, command round-robin).
``--modality oracle`` (the default) loads no recognizer, so what is measured is the env, the
operator's clip cache, noise and physics; ``av``, ``audio`` or ``video`` adds the shipped model, as
``navir eval`` runs it. For each entry of ``--workers``, 1 runs in this process and ``W > 1`` runs the
same episodes split into ``W`` contiguous shares, one per spawned worker process
(:func:`navir_avsr.runtime.workers.worker_pool`). Every process builds its env first, then records its
RSS (``/proc/self/status`` VmRSS, and VmHWM, the peak so far), on glibc the malloc heap in use and
free (``mallinfo2``), and the operator's clip cache (:class:`navir_env.operator.ClipCache`: clips,
bytes, evictions) before its first episode (sample ``episodes`` 0) and every ``--every`` of its
episodes; episode records are not kept, only their wall times and errors, so the bench itself does
not grow.

Prints JSON: per run, the episodes, the errors (count and the first few), per-episode wall time
(mean, p50, p95, max), and per process its samples, its RSS growth from the first sample at or after
``--warmup`` episodes to the last (``rss_after_warmup``: per cent, and KB per episode; ``--warmup 0``,
the default, counts from episode 0), ``caches_full_at`` (the episode of that process after which its
clip cache first evicted, i.e. had reached its bound; None if it never did) and the RSS growth from the
first sample at or after that episode to the last (``rss_after_caches_full``). The soak target is 0
errors and RSS flat within 10 % once the caches are full. The episodes trim the C heap themselves
(every :data:`agents.evaluate.TRIM_EVERY` episodes, as in ``navir eval``); the output records that
interval.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import gc
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


class _MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]


def _libc():
    """glibc, or None where it (or its ``mallinfo2``, glibc >= 2.33) is absent."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallinfo2.restype = _MallInfo2
        return libc
    except (OSError, AttributeError):
        return None


def _rss_kb(field: str = "VmRSS") -> int | None:
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def _clip_cache(env_kwargs: dict, modality: str):
    """The clip cache of this process's episode env (None for a clip source without one)."""
    from agents.evaluate import episode_env

    # episode_env is the env run_episode uses (rebuilt after a crashed episode): read the live one.
    return getattr(episode_env(env_kwargs, modality).unwrapped.clip_source, "clip_cache", None)


def _sample(libc, episodes: int, cache) -> dict:
    gc.collect()  # so a sample counts what is referenced, not what the collector has yet to free
    # VmHWM, the peak RSS so far, also catches the heap's highs between two trims, which VmRSS
    # sampled on a trim's episode would miss.
    s: dict = {"episodes": episodes, "rss_kb": _rss_kb(), "peak_rss_kb": _rss_kb("VmHWM")}
    if libc is not None:
        m = libc.mallinfo2()
        s.update(heap_in_use_kb=m.uordblks >> 10, heap_free_kb=m.fordblks >> 10, mmapped_kb=m.hblkhd >> 10)
    if cache is not None:
        s["clip_cache"] = {"clips": len(cache), "kb": cache.nbytes >> 10, "max_kb": cache.max_bytes >> 10,
                           "evictions": cache.evictions}
    return s


def soak_share(env_kwargs: dict, indices: list[int], seed: int, every: int, modality: str = "oracle") -> dict:
    """Run the episodes ``indices`` in this process; their wall times, errors and this process's samples.

    The env (and recognizer) is built first, so the sample at episode 0 is the process as it starts
    its first episode; then one sample every ``every`` episodes and one after the last.
    ``clip_cache_full_at``: the episode (of this process, from 1) after which its clip cache first
    evicted, i.e. reached its bound; None if it never did.
    """
    from agents.evaluate import episode_commands, run_episode

    libc = _libc()
    commands = episode_commands()
    walls: list[float] = []
    errors: list[dict] = []
    samples = [_sample(libc, 0, _clip_cache(env_kwargs, modality))]
    full_at = None
    t0 = time.perf_counter()
    for n, i in enumerate(indices, 1):
        rec = run_episode(env_kwargs, seed + i, "scripted", command=commands[i % len(commands)],
                          modality=modality, index=i)
        walls.append(rec["wall_s"])
        if rec["error"] is not None:
            errors.append({"index": i, "seed": seed + i, "error": rec["error"]})
        cache = _clip_cache(env_kwargs, modality)
        if full_at is None and cache is not None and cache.evictions > 0:
            full_at = n
        if n % every == 0 or n == len(indices):
            samples.append(_sample(libc, n, cache))
    return {"pid": os.getpid(), "episodes": len(indices), "wall_s": round(time.perf_counter() - t0, 2),
            "episode_wall_s": walls, "errors": errors, "rss": samples, "clip_cache_full_at": full_at}


def _growth(samples: list[dict], warmup: int) -> dict:
    """RSS growth from the first sample at or after ``warmup`` episodes to the last."""
    after = [s for s in samples if s["episodes"] >= warmup and s["rss_kb"] is not None]
    if len(after) < 2:
        return {"note": f"fewer than two samples at or after {warmup} episodes"}
    first, last = after[0], after[-1]
    return {"from_episode": first["episodes"], "to_episode": last["episodes"],
            "rss_growth_pct": round(100.0 * (last["rss_kb"] - first["rss_kb"]) / first["rss_kb"], 2),
            "kb_per_episode": round((last["rss_kb"] - first["rss_kb"]) / (last["episodes"] - first["episodes"]), 2)}


def _after_caches_full(share: dict) -> dict:
    """RSS growth of a process from the first sample at or after its clip cache filled to the last."""
    if share["clip_cache_full_at"] is None:
        return {"note": "the clip cache never reached its bound"}
    return _growth(share["rss"], share["clip_cache_full_at"])


def _quantile(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def run(episodes: int, workers: int, *, env_kwargs: dict, seed: int, every: int, warmup: int,
        modality: str = "oracle") -> dict:
    """One soak run: in this process (``workers == 1``) or split over ``workers`` spawned processes."""
    t = time.perf_counter()
    if workers == 1:
        shares = [soak_share(env_kwargs, list(range(episodes)), seed, every, modality)]
    else:
        from navir_avsr.runtime.workers import worker_pool

        # Contiguous shares, one per worker: each process soaks for its whole share, as a worker of
        # navir eval does, and its samples are its own.
        bounds = [round(k * episodes / workers) for k in range(workers + 1)]
        with worker_pool(workers) as pool:
            futures = [pool.submit(soak_share, env_kwargs, list(range(bounds[k], bounds[k + 1])), seed, every,
                                   modality) for k in range(workers)]
            shares = [f.result() for f in futures]
    walls = [w for s in shares for w in s["episode_wall_s"]]
    errors = [e for s in shares for e in s["errors"]]
    return {
        "workers": workers, "episodes": len(walls), "total_wall_s": round(time.perf_counter() - t, 2),
        "errors": len(errors), "first_errors": errors[:5],
        "episode_wall_s": {"mean": round(sum(walls) / len(walls), 4), "p50": _quantile(walls, 0.5),
                           "p95": _quantile(walls, 0.95), "max": max(walls)},
        "processes": [{"pid": s["pid"], "episodes": s["episodes"], "rss": s["rss"],
                       "rss_after_warmup": _growth(s["rss"], warmup), "caches_full_at": s["clip_cache_full_at"],
                       "rss_after_caches_full": _after_caches_full(s)} for s in shares],
    }


def main(argv: list[str] | None = None) -> int:
    from agents.factory import MODALITIES

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=10_000)
    p.add_argument("--workers", default="1,2", help="comma list: 1 = in this process, W > 1 = W worker processes")
    p.add_argument("--every", type=int, default=500, help="record RSS every this many episodes of a process")
    p.add_argument("--warmup", type=int, default=0,
                   help="episodes of a process before its rss_after_warmup figure starts (default 0: from the start)")
    p.add_argument("--snr-db", type=float, default=-10.0)
    p.add_argument("--noise", default="machinery")
    p.add_argument("--modality", default="oracle", choices=MODALITIES,
                   help="how the policy hears the command (default oracle: no recognizer loads)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    worker_counts = [int(w) for w in args.workers.split(",")]
    if args.episodes < 1 or args.every < 1 or any(w < 1 for w in worker_counts):
        p.error("--episodes, --every and every --workers entry must be >= 1")
    if args.warmup < 0:
        p.error("--warmup must be >= 0")

    import mujoco

    from agents.evaluate import TRIM_EVERY

    env_kwargs = {"snr_db": args.snr_db, "noise": args.noise, "speakers": "unseen"}
    out: dict = {"bench": f"soak: {args.modality} command, scripted expert, distinct seeds",
                 "episodes": args.episodes, "every": args.every, "warmup": args.warmup, "seed": args.seed,
                 "modality": args.modality,
                 "snr_db": args.snr_db, "noise": args.noise, "trim_every": TRIM_EVERY,
                 "mujoco_version": mujoco.__version__, "python": platform.python_version(),
                 "cpus": os.cpu_count(), "runs": []}
    for w in worker_counts:
        out["runs"].append(run(args.episodes, w, env_kwargs=env_kwargs, seed=args.seed, every=args.every,
                               warmup=args.warmup, modality=args.modality))
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
