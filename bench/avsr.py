"""Speed of the shipped recognizer on one CPU core, JSON.

* windows per second of the ``av`` model alone (features precomputed), over
  a batch of clips the way evaluation feeds it, and for one 3 s clip;
* latency of a whole 3 s command: features (log-mel + lip frames + windows),
  model, constrained beam search, i.e. ``Recognizer.recognize``.

Figures are the minimum over repeats (the least disturbed by other processes
on a shared machine); the median is printed beside it.  Targets: >= 150
windows/s, <= 60 ms per 3 s command (issue 25's batch-decode budget, which
replaced 30 ms). ``--backend integer`` times the whole command on the integer
path, as closed loop decodes.  Uses a real unseen-speaker clip from the corpus
cache if there is one, else synthetic input of the same shape (speed does not
depend on the values).

    python bench/avsr.py [--model av] [--repeats 20] [--threads 1] [--backend integer]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np
import torch

#: Batch decode budget per 3 s command on one core, ms.
RECOGNIZE_BUDGET_MS = 60


def timed(fn, repeats: int) -> tuple[float, float]:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts), statistics.median(ts)


def clip_3s():
    """(audio, frames, source) of about 3 s."""
    try:
        from navir_avsr.data.corpus import Corpus, CorpusSpec

        c = Corpus(CorpusSpec())
        for it in c.items("unseen"):
            if c.is_cached(it):
                clip = c.load(it)
                if clip.frames.shape[0] >= 60:
                    n = 75
                    idx = np.minimum(np.arange(n), clip.frames.shape[0] - 1)  # pad to 3 s by holding the last frame
                    audio = np.resize(clip.audio, 48000) if clip.audio.size < 48000 else clip.audio[:48000]
                    return audio.astype(np.float32), clip.frames[idx], f"corpus clip {it.clip_id} (padded to 3 s)"
    except Exception:
        pass
    rng = np.random.default_rng(0)
    return ((0.1 * rng.standard_normal(48000)).astype(np.float32), rng.integers(0, 256, (75, 44, 88), dtype=np.uint8),
            "synthetic")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="av")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--batch", type=int, default=8, help="clips per model call for the throughput figure")
    ap.add_argument("--backend", default="torch", choices=("torch", "integer"),
                    help="what runs the network in the whole-command figure (closed loop decodes QAT models on "
                         "integer); the model-only figures are torch's")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from navir_avsr.model.nn.navir import model_inputs
    from navir_avsr.model.recognizer import Recognizer

    rec = Recognizer.load(args.model)
    run = Recognizer.load(args.model, backend=args.backend) if args.backend != "torch" else rec
    audio, frames, source = clip_3s()
    feats = rec.features_of(audio, 16000, frames)
    x1, _ = model_inputs(rec.model, [feats])
    xb, counts = model_inputs(rec.model, [feats] * args.batch)
    model = rec.model.eval()
    with torch.no_grad():
        m1, m1_med = timed(lambda: model(**x1), args.repeats)
        mb, mb_med = timed(lambda: model(**xb), max(3, args.repeats // 4))
    f, f_med = timed(lambda: rec.features_of(audio, 16000, frames), args.repeats)
    logits = rec.logits(audio, 16000, frames)
    d, d_med = timed(lambda: rec.decoder(logits), args.repeats)
    e2e, e2e_med = timed(lambda: run.recognize(audio, 16000, frames), args.repeats)
    n = feats.n_windows
    out = {
        "model": run.info(), "input": source, "clip_seconds": 3.0, "windows": n, "frames": int(frames.shape[0]),
        "threads": args.threads, "torch": torch.__version__, "cpu": platform.processor() or platform.machine(),
        "windows_per_s_one_clip": round(n / m1, 1),
        "windows_per_s_batched": round(sum(counts) / mb, 1), "batch_clips": args.batch,
        "model_ms_3s": round(1e3 * m1, 2), "features_ms_3s": round(1e3 * f, 2), "beam_decode_ms_3s": round(1e3 * d, 3),
        "recognize_ms_3s": round(1e3 * e2e, 2), "recognize_ms_3s_median": round(1e3 * e2e_med, 2),
        "model_ms_3s_median": round(1e3 * m1_med, 2),
        "targets": {"windows_per_s": 150, "recognize_ms_3s": RECOGNIZE_BUDGET_MS},
    }
    out["meets"] = {"windows_per_s": out["windows_per_s_one_clip"] >= 150,
                    "recognize_ms_3s": out["recognize_ms_3s"] <= RECOGNIZE_BUDGET_MS}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
