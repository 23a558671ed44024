"""Corpus generation speed: clips per second on one core, and a full corpus build.

    python bench/corpus.py            # both figures (the build takes a few minutes)
    python bench/corpus.py --quick    # the per-core rate only

Prints one JSON object.  Targets (issue 2): at least 20 clips/s per core.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

import numpy as np


def clips_per_second(n: int, seed: int = 0) -> dict:
    from navir_avsr.data.corpus import Corpus, CorpusSpec

    corpus = Corpus(CorpusSpec(name="bench", seed=seed), cache_dir=tempfile.mkdtemp())
    items = corpus.all_items()
    pick = np.random.default_rng(seed).choice(len(items), n + 3, replace=False)
    for i in pick[:3]:  # warm-up: library load, first voice
        corpus.synthesise(items[i])
    audio_s = 0.0
    t0 = time.perf_counter()
    for i in pick[3:]:
        audio_s += corpus.synthesise(items[i]).duration
    dt = time.perf_counter() - t0
    return {"clips": n, "seconds": round(dt, 3), "clips_per_second_per_core": round(n / dt, 2),
            "mean_clip_seconds": round(audio_s / n, 3), "real_time_factor": round(audio_s / dt, 1)}


def build_time(train_speakers: int, workers: int) -> dict:
    from navir_avsr.data.corpus import Corpus, CorpusSpec

    with tempfile.TemporaryDirectory() as cache:
        corpus = Corpus(CorpusSpec(name="bench", train_speakers=train_speakers), cache_dir=cache)
        items = corpus.items("train", "unseen")
        t0 = time.perf_counter()
        corpus.build(items, workers=workers, progress=False)
        dt = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in corpus.clip_dir.glob("*.npz"))
    return {"clips": len(items), "speakers": train_speakers, "workers": workers, "seconds": round(dt, 1),
            "clips_per_second": round(len(items) / dt, 2), "cache_mb": round(size / 2**20, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="skip the full build")
    ap.add_argument("--clips", type=int, default=100)
    ap.add_argument("--speakers", type=int, default=20)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    args = ap.parse_args()
    from importlib.metadata import version

    from navir_avsr import __version__

    out = {
        "bench": "corpus",
        "navir_avsr": __version__,
        "espeakng_loader": version("espeakng-loader"),
        "load_average_at_start": round(os.getloadavg()[0], 2),
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "single_core": clips_per_second(args.clips),
    }
    if not args.quick:
        out["build"] = build_time(args.speakers, args.workers)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
