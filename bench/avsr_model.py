"""Speed of the NAVIR recognizer alone (no corpus, untrained weights), one CPU thread, JSON.

For a 3 s command (75 frames, 25 windows with the default windowing) it
times: features (log-mel + lip frames + windows), the model per modality
(float, and fake-quantized QAT), constrained beam search (beam 8), and the
whole chain.  Figures are the minimum over repeats, the least disturbed by
other processes on a shared machine.

    python bench/avsr_model.py [--repeats 15] [--seconds 3.0] [--channels-last]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navir_avsr.lang.grammar import NAVIR  # noqa: E402
from navir_avsr.model.decode import BeamDecoder  # noqa: E402
from navir_avsr.model.features import FeatureConfig, extract  # noqa: E402
from navir_avsr.model.nn.layers import AkidaConv, AkidaDense, AkidaSeparable  # noqa: E402
from navir_avsr.model.nn.navir import NavirAVSR, collate  # noqa: E402
from navir_avsr.model.nn.quant import prepare_qat, qat_blocks  # noqa: E402


def best_ms(fn, repeats: int) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best * 1e3


def count_macs(model: NavirAVSR, inputs: dict) -> int:
    """Multiply-accumulates of one forward pass, from the blocks' output shapes."""
    total = [0]

    def hook(b, inp, out):
        if isinstance(b, AkidaConv):
            total[0] += out.numel() * b.conv.in_channels * b.kernel**2
        elif isinstance(b, AkidaSeparable):
            n, o, h, w = out.shape
            total[0] += n * h * w * b.dw.in_channels * (b.kernel**2 + o)
        elif isinstance(b, AkidaDense):
            total[0] += out.numel() * b.fc.in_features

    hooks = [b.register_forward_hook(hook) for _, b in qat_blocks(model)]
    with torch.inference_mode():
        model(**inputs)
    for h in hooks:
        h.remove()
    return total[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--channels-last", action="store_true", help="channels-last tensors (oneDNN)")
    ap.add_argument("--modalities", default="av,audio,video")
    ap.add_argument("--no-qat", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = FeatureConfig()
    rng = np.random.default_rng(0)
    n = int(args.seconds * cfg.sample_rate)
    audio = (0.1 * rng.standard_normal(n)).astype(np.float32)
    frames = rng.integers(0, 256, (int(round(args.seconds * cfg.fps)), 44, 88), dtype=np.uint8)
    feats = extract(audio, cfg.sample_rate, frames, cfg)
    decoder = BeamDecoder(NAVIR, beam=8)
    V = len(decoder.vocab)
    out: dict = {
        "clip_seconds": args.seconds, "windows": feats.n_windows, "frames": int(frames.shape[0]),
        "threads": args.threads, "channels_last": args.channels_last, "torch": torch.__version__,
        "cpu": platform.processor() or platform.machine(), "feature_config": cfg.to_dict(),
        "features_ms": round(best_ms(lambda: extract(audio, cfg.sample_rate, frames, cfg), args.repeats), 3),
    }
    logits = rng.normal(size=(feats.n_windows, V)) * 3
    out["beam_decode_ms"] = round(best_ms(lambda: decoder(logits), args.repeats), 3)
    for modality in args.modalities.split(","):
        model = NavirAVSR(V, modality).eval()
        inputs, _ = collate([feats])
        if not model.uses_video:
            inputs = {k: v for k, v in inputs.items() if k == "spec"}
        if not model.uses_audio:
            inputs.pop("spec", None)
        if args.channels_last:
            model = model.to(memory_format=torch.channels_last)
            inputs = {k: (v.contiguous(memory_format=torch.channels_last) if v.dim() == 4 else v)
                      for k, v in inputs.items()}
        macs = count_macs(model, inputs)
        row = {"params": sum(p.numel() for p in model.parameters()), "macs_per_command": macs,
               "macs_per_window": round(macs / feats.n_windows)}
        variants = [("float", model)]
        if not args.no_qat:
            qmodel = NavirAVSR(V, modality).eval()
            qmodel.load_state_dict(model.state_dict())
            prepare_qat(qmodel, [inputs])
            variants.append(("qat", qmodel.eval()))
        for tag, m in variants:
            with torch.inference_mode():
                ms = best_ms(lambda: m(**inputs), args.repeats)

                def chain():
                    f = extract(audio if m.uses_audio else None, cfg.sample_rate, frames if m.uses_video else None,
                                cfg)
                    x, _ = collate([f])
                    decoder(m(**x).numpy())

                row[tag] = {"model_ms": round(ms, 2), "windows_per_s": round(feats.n_windows / ms * 1e3, 1),
                            "command_ms": round(best_ms(chain, max(3, args.repeats // 3)), 2)}
        out[modality] = row
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
