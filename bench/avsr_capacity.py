"""The spectrogram encoder's size against accuracy, NPs and milliseconds (Markdown, JSON, PNG).

Reads the runs of ``recipes/avsr_capacity.sh`` (``RUNS/audio_a<ALPHA>[_band]/last.pt``, audio-only
float models trained alike) and, for each, measures

* command accuracy on ``--count`` unseen-speaker clips of the recipe's corpus, clean and at
  -10 dB machinery (``navir_avsr.training.evaluate.evaluate``, the same seeded clips for
  every run);
* command accuracy on Festival voices no training saw (``bench/heldout_engine.py``, clean,
  ``--festival-count`` sentences x its 3 voices), the held-out engine;
* the NPs its spectrogram encoder takes on a virtual AKD1000 (``Minimal`` mapping) and
  whether it maps in one hardware sequence (``hw_only``), with the ``akida`` extra. The
  mapping depends on the layers' shapes, not on their trained values, so it is taken of the
  same architecture with weights drawn over the full quantized range;
* milliseconds of the spectrogram encoder for the 25 windows of a 3 s command on one core
  (minimum of ``--repeats``), and of the whole decode of an ``av`` model of that width
  (the shipped video encoder beside it, head and beam search included): the
  ``bench/avsr.py`` budget is 60 ms.

Writes ``OUT/capacity.md``, ``OUT/capacity.json`` and ``OUT/capacity.png`` (accuracy against
NPs and against milliseconds).

    python bench/avsr_capacity.py RUNS --out docs/avsr
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from navir_avsr.data.corpus import Corpus, CorpusSpec  # noqa: E402
from navir_avsr.runtime.versions import versions  # noqa: E402
from navir_avsr.training.evaluate import evaluate  # noqa: E402

#: The recipe's corpus (recipes/avsr_capacity.sh).
CORPUS = {"seed": 0, "train_speakers": 1200, "unseen_speakers": 8, "voices": "wide", "train_sentences": 24}
#: Batch decode budget per 3 s command on one core (issue 25), ms.
DECODE_BUDGET_MS = 60.0
RUN_NAME = re.compile(r"audio_a([0-9.]+)(_band)?")


def run_settings(run: Path) -> tuple[float, str]:
    """(alpha, normalisation) of a run folder ``audio_a<ALPHA>`` (sliding) or ``audio_a<ALPHA>_band``."""
    m = RUN_NAME.fullmatch(run.name)
    if m is None:
        raise ValueError(f"{run}: not a run folder of recipes/avsr_capacity.sh")
    return float(m.group(1)), "band" if m.group(2) else "sliding"


def finished(run: Path) -> bool:
    """Whether the run folder holds a finished run: its log's last event is ``done`` at the planned step count."""
    log = run / "log.jsonl"
    if not (run / "last.pt").is_file() or not log.is_file():
        return False
    events = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    starts = [e for e in events if e.get("event") == "start"]
    return bool(starts and events[-1].get("event") == "done"
                and events[-1].get("step") == starts[-1].get("total_steps"))


def _heldout_module():
    spec = importlib.util.spec_from_file_location("heldout_engine", ROOT / "bench" / "heldout_engine.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def festival_accuracy(model: Path, count: int, threads: int) -> dict | None:
    """Clean command accuracy on the held-out Festival voices, or None where Festival is not installed."""
    h = _heldout_module()
    if not set(h.FESTIVAL_VOICES) <= set(h.festival_voices_installed()):
        return None
    result = h.main(["--model", str(model), "--no-pocketsphinx", "--count", str(count), "--conditions", "clean",
                     "--threads", str(threads)])
    return next(iter(result["results"].values()))["clean"]["all"]


def encoder_nps(alpha: float) -> dict | None:
    """NPs of the spectrogram encoder (and head) of width ``alpha`` on a virtual AKD1000, or None without akida."""
    import torch

    from navir_avsr.lang.grammar import NAVIR
    from navir_avsr.model.decode import Vocab
    from navir_avsr.model.features import FeatureConfig
    from navir_avsr.model.nn import NavirAVSR
    from navir_avsr.model.nn.akida_engine import AkidaUnavailable, export_model, map_part
    from navir_avsr.model.nn.quant import prepare_qat

    torch.manual_seed(0)
    m = NavirAVSR(len(Vocab(NAVIR)), "audio", alpha_spec=alpha).eval()
    with torch.no_grad():  # full-range weights and zero biases: values the engine's integer formats hold
        for mod in m.modules():
            if isinstance(mod, (torch.nn.Conv2d, torch.nn.Linear)):
                mod.weight.uniform_(-1, 1)
                if mod.bias is not None:
                    mod.bias.zero_()
    prepare_qat(m, [{"spec": torch.randint(0, 256, (8, 1, 112, 60)).float()}])
    with torch.no_grad():
        for mod in m.modules():
            if hasattr(mod, "act_max"):
                mod.act_max.fill_(6.0)
    try:
        parts = export_model(m, FeatureConfig())
    except AkidaUnavailable:
        return None
    out = {}
    for part, model in parts.models.items():
        mp = map_part(model, part)
        out[part] = {"nps": mp.nps, "hw_only": mp.hw_only, "sequences": len(mp.sequences),
                     "device_nps": mp.device_nps}
    return out


def encoder_ms(alpha: float, repeats: int) -> tuple[float, float]:
    """(min, median) ms of the spectrogram encoder of width ``alpha`` on the 25 windows of a 3 s command, one thread."""
    import torch

    from navir_avsr.model.nn.navir import SpectrogramEncoder

    torch.set_num_threads(1)
    enc = SpectrogramEncoder(alpha).eval()
    x = torch.randint(0, 256, (25, 1, 112, 60)).float()
    ts = []
    with torch.no_grad():
        enc(x)
        for _ in range(repeats):
            t = time.perf_counter()
            enc(x)
            ts.append(1e3 * (time.perf_counter() - t))
    return min(ts), statistics.median(ts)


def av_decode_ms(alpha: float, repeats: int) -> float:
    """Minimum ms of a whole 3 s ``av`` decode (features, encoders, head, beam), spectrogram encoder of ``alpha``."""
    import torch

    from navir_avsr.lang.grammar import NAVIR
    from navir_avsr.model.decode import Vocab
    from navir_avsr.model.features import FeatureConfig
    from navir_avsr.model.nn import NavirAVSR
    from navir_avsr.model.recognizer import Recognizer

    torch.set_num_threads(1)
    torch.manual_seed(0)
    rec = Recognizer(NavirAVSR(len(Vocab(NAVIR)), "av", alpha_spec=alpha).eval(),
                     FeatureConfig(spec_norm="sliding", frame_norm="sliding"), f"av_a{alpha}")
    rng = np.random.default_rng(0)
    audio = (0.1 * rng.standard_normal(48000)).astype(np.float32)
    frames = rng.integers(0, 256, (75, 44, 88), dtype=np.uint8)
    rec.recognize(audio, 16000, frames)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        rec.recognize(audio, 16000, frames)
        ts.append(1e3 * (time.perf_counter() - t))
    return min(ts)


def measure(run: Path, corpus, *, count: int, festival_count: int, repeats: int, threads: int) -> dict:
    from navir_avsr.model.recognizer import Recognizer

    alpha, norm = run_settings(run)
    model = run / "last.pt"
    rec = Recognizer.load(model, threads=threads)
    from navir_avsr.model.modelio import load_model_file
    from navir_avsr.training.ship import wall_time_s

    row = {"run": run.name, "alpha": alpha, "norm": norm, "params": rec.info()["params"],
           "steps": load_model_file(model)["extra"].get("step"),
           "train_wall_s": round(wall_time_s(run / "log.jsonl"), 1)}
    for name, snr in (("clean", None), ("m10", -10.0)):
        r = evaluate(rec, corpus, snr_db=snr, count=count)
        row[f"unseen_{name}"] = round(r["command_accuracy"], 4)
        row["n_unseen"] = r["n"]
    fest = festival_accuracy(model, festival_count, threads)
    row["festival_clean"] = None if fest is None else fest["command_accuracy"]
    row["n_festival"] = None if fest is None else fest["n"]
    row["nps"] = encoder_nps(alpha)
    row["encoder_ms"], row["encoder_ms_median"] = (round(v, 2) for v in encoder_ms(alpha, repeats))
    row["av_decode_ms"] = round(av_decode_ms(alpha, repeats), 2)
    return row


def plot_points(rows: list[dict]) -> dict[str, list[tuple[float, float, str]]]:
    """The plotted data: per measure, (NPs or ms, accuracy %, label) of every sliding run with that figure."""
    out: dict[str, list[tuple[float, float, str]]] = {"nps": [], "ms": []}
    for r in sorted((r for r in rows if r["norm"] == "sliding"), key=lambda r: r["alpha"]):
        label = f"alpha {r['alpha']:g}"
        if r.get("nps"):
            out["nps"].append((float(r["nps"]["spec"]["nps"]), 100 * r["unseen_clean"], label))
        out["ms"].append((float(r["av_decode_ms"]), 100 * r["unseen_clean"], label))
    return out


def markdown(rows: list[dict], meta: dict) -> str:
    def pct(v):
        return "-" if v is None else f"{100 * v:.1f} %"

    lines = ["# Spectrogram encoder capacity", "",
             f"`python bench/avsr_capacity.py {meta['runs']} --out {meta['out']}` on runs of "
             f"`bash recipes/avsr_capacity.sh`; unseen speakers n = {meta['count']} per cell, Festival n = "
             f"{meta['festival_n']}. NPs: the spectrogram encoder on a virtual AKD1000 (minimal mapping, of "
             f"{meta.get('device_nps', '?')}); ms: one core, min of {meta['repeats']}. Decode budget "
             f"{DECODE_BUDGET_MS:g} ms per 3 s command.", "",
             "| run | alpha | norm | params | unseen clean | unseen -10 dB | Festival clean | spec NPs | hw_only | "
             "encoder ms (25 windows) | av decode ms | steps | train wall |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["norm"], r["alpha"])):
        nps = r.get("nps") or {}
        spec = nps.get("spec", {})
        budget = "" if r["av_decode_ms"] <= DECODE_BUDGET_MS else " (over budget)"
        lines.append(f"| {r['run']} | {r['alpha']:g} | {r['norm']} | {r['params'] / 1e3:.0f}k | "
                     f"{pct(r['unseen_clean'])} | {pct(r['unseen_m10'])} | {pct(r['festival_clean'])} | "
                     f"{spec.get('nps', '-')} | {spec.get('hw_only', '-')} | {r['encoder_ms']:.1f} | "
                     f"{r['av_decode_ms']:.1f}{budget} | {r['steps']} | {r['train_wall_s'] / 3600:.1f} h |")
    lines += ["", "Versions: " + ", ".join(f"{k} {v}" for k, v in meta["versions"].items())]
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = plot_points(rows)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, key, xlabel in ((axes[0], "nps", "spectrogram encoder NPs (AKD1000)"),
                            (axes[1], "ms", "av decode, ms per 3 s command (1 core)")):
        if pts[key]:
            x, y, labels = zip(*pts[key])
            ax.plot(x, y, "o-")
            for xi, yi, lab in pts[key]:
                ax.annotate(lab, (xi, yi), textcoords="offset points", xytext=(4, -10), fontsize=8)
        if key == "ms":
            ax.axvline(DECODE_BUDGET_MS, ls="--", c="grey")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("command accuracy, unseen, clean (%)")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, help="the recipe's run folder (RUNS of recipes/avsr_capacity.sh)")
    ap.add_argument("--out", type=Path, required=True, help="folder for capacity.md, .json, .png")
    ap.add_argument("--count", type=int, default=300, help="unseen-speaker clips per cell (default 300)")
    ap.add_argument("--festival-count", type=int, default=30,
                    help="Festival sentences (x 3 voices; default 30, n = 90)")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    runs = sorted(p for p in args.runs.iterdir() if RUN_NAME.fullmatch(p.name) and finished(p))
    if not runs:
        ap.error(f"{args.runs}: no finished run folders (audio_a<ALPHA>[_band]/last.pt)")
    corpus = Corpus(CorpusSpec(**CORPUS))
    rows = [measure(r, corpus, count=args.count, festival_count=args.festival_count, repeats=args.repeats,
                    threads=args.threads) for r in runs]
    meta = {"runs": str(args.runs), "out": str(args.out), "count": args.count, "festival_n": 3 * args.festival_count,
            "repeats": args.repeats, "versions": versions(),
            "device_nps": next((r["nps"]["spec"]["device_nps"] for r in rows if r.get("nps")), None)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "capacity.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    (args.out / "capacity.md").write_text(markdown(rows, meta))
    plot(rows, args.out / "capacity.png")
    print(json.dumps({"meta": meta, "rows": rows}, indent=2))
    return {"meta": meta, "rows": rows}


if __name__ == "__main__":
    main()
