"""What a person waits for after the end of speech, streamed and not, as the spectrogram encoder grows (JSON).

For ``av`` models with streaming features (``sliding``) and spectrogram encoders of each width in
``--alphas``, on a 3 s command on one core:

* ``whole_ms``: ``Recognizer.recognize`` on the whole clip, what a decode at the end of speech costs
  when nothing was computed before;
* ``finish_ms``: :meth:`StreamingDecode.finish` after the clip was pushed in ``--chunk-ms`` chunks,
  what is left once the last chunk has arrived (the last windows, the head, the beam search);
* ``push_ms``: the most one chunk's push took (the work done while the operator speaks).

The weights are random: time does not depend on them. Minimum over ``--repeats`` (median beside).

    python bench/streaming.py [--alphas 0.25,0.5,0.75] [--repeats 10] [--chunk-ms 40]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navir_avsr.runtime.versions import versions  # noqa: E402


def measure(alpha: float, repeats: int, chunk_ms: float, backend: str) -> dict:
    from navir_avsr.lang.grammar import NAVIR
    from navir_avsr.model.decode import Vocab
    from navir_avsr.model.features import FeatureConfig
    from navir_avsr.model.nn import NavirAVSR
    from navir_avsr.model.nn.navir import model_inputs
    from navir_avsr.model.nn.quant import prepare_qat
    from navir_avsr.model.recognizer import Recognizer
    from navir_avsr.model.streaming import StreamingDecode

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    audio = (0.1 * rng.standard_normal(48000)).astype(np.float32)
    frames = rng.integers(0, 256, (75, 44, 88), dtype=np.uint8)
    features = FeatureConfig(spec_norm="sliding", frame_norm="sliding")
    model = NavirAVSR(len(Vocab(NAVIR)), "av", alpha_spec=alpha).eval()
    if backend == "integer":
        probe = Recognizer(model, features, "probe")
        prepare_qat(model, [model_inputs(model, [probe.features_of(audio, 16000, frames)])[0]])
    rec = Recognizer(model.eval(), features, f"av_a{alpha}", backend=backend)
    step_a, step_v = int(16000 * chunk_ms / 1000), chunk_ms / 40.0

    def streamed() -> tuple[float, float]:
        s = StreamingDecode(rec)
        longest, t, f = 0.0, 0, 0.0
        while t < audio.size:
            f1 = min(frames.shape[0], int(round(f + step_v)))
            t0 = time.perf_counter()
            s.push(audio[t:t + step_a], frames[int(round(f)):f1] if f1 > int(round(f)) else None)
            longest = max(longest, time.perf_counter() - t0)
            t, f = t + step_a, f + step_v
        t0 = time.perf_counter()
        s.finish()
        return time.perf_counter() - t0, longest

    rec.recognize(audio, 16000, frames), streamed()  # warm up: oneDNN builds its primitives once
    whole, finish, push = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        rec.recognize(audio, 16000, frames)
        whole.append(time.perf_counter() - t0)
        a, b = streamed()
        finish.append(a)
        push.append(b)
    ms = lambda xs: round(1e3 * min(xs), 2)  # noqa: E731
    med = lambda xs: round(1e3 * statistics.median(xs), 2)  # noqa: E731
    return {"alpha_spec": alpha, "whole_ms": ms(whole), "whole_ms_median": med(whole), "finish_ms": ms(finish),
            "finish_ms_median": med(finish), "push_ms_max": ms(push), "push_ms_max_median": med(push)}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--alphas", default="0.25,0.5,0.75", help="spectrogram encoder widths, comma-separated")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--chunk-ms", type=float, default=40.0, help="audio per push (a microphone block)")
    ap.add_argument("--backend", default="torch", choices=("torch", "integer"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rows = [measure(float(a), args.repeats, args.chunk_ms, args.backend) for a in args.alphas.split(",") if a]
    out = {"bench": "streaming", "backend": args.backend, "chunk_ms": args.chunk_ms, "clip_s": 3.0,
           "cpu": platform.processor() or platform.machine(), "rows": rows, "versions": versions()}
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
