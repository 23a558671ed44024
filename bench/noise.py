"""Benchmark and character report for the procedural noise classes; prints JSON.

    python bench/noise.py [--draws 40] [--seconds 3] [--rates 16000 44100]

Reports, per class: generation speed (times real time, one core), and the
range over ``--draws`` test-split draws of each measure of
:func:`navir_avsr.speech.noise.analysis.character`; plus the worst SNR error
of :func:`mix` over -20..+20 dB for every class.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navir_avsr.speech.noise import NOISE_CLASSES, MachineryNoise, ProceduralNoise, measure_snr_db, mix_parts  # noqa: E402
from navir_avsr.speech.noise.analysis import character  # noqa: E402


def speed(source, seconds: float, rate: int, repeats: int = 10) -> float:
    rng = np.random.default_rng(0)
    source.sample(int(seconds * rate), rate, rng)  # warm caches and imports
    t = time.perf_counter()
    for _ in range(repeats):
        source.sample(int(seconds * rate), rate, rng)
    return repeats * seconds / (time.perf_counter() - t)


def _range(values: list[float]) -> list[float] | None:
    """[min, max] ignoring NaN (pulse_rate_hz is NaN for noise that does not repeat)."""
    v = np.asarray(values, dtype=float)
    return None if np.all(np.isnan(v)) else [round(float(np.nanmin(v)), 3), round(float(np.nanmax(v)), 3)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--rates", type=int, nargs="+", default=[16000, 44100])
    args = ap.parse_args()
    out: dict = {"seconds_per_draw": args.seconds, "draws": args.draws, "classes": {}}
    for kind in NOISE_CLASSES:
        src = ProceduralNoise(kind, "test")
        entry: dict = {}
        for rate in args.rates:
            chars = [character(src.sample(int(args.seconds * rate), rate, np.random.default_rng(s)), rate)
                     for s in range(args.draws)]
            entry[str(rate)] = {
                "x_real_time": round(speed(src, args.seconds, rate), 1),
                **{k: _range([c[k] for c in chars]) for k in chars[0]},
            }
        speech = np.sin(2 * np.pi * 150 * np.arange(3 * 16000) / 16000) * 0.1
        noise = src.sample(speech.size, 16000, np.random.default_rng(1))
        errs = [abs(measure_snr_db(*mix_parts(speech, noise, snr)) - snr) for snr in np.arange(-20, 20.5, 0.5)]
        entry["max_snr_error_db"] = float(f"{max(errs):.2e}")
        out["classes"][kind] = entry
    out["machinery_x_real_time_16k"] = round(speed(MachineryNoise("test"), args.seconds, 16000), 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
