"""Sparsity-aware fine-tuning: command accuracy against firing rate, energy before and after (Markdown, JSON, PNG).

Reads the runs of ``recipes/avsr_sparse.sh`` (``RUNS/sparse_<LAMBDA>/last.pt`` and
its ``eval_m10.json``, ``navir avsr eval --snr-db -10`` on all 1464 unseen clips)
and the shipped ``av`` model, and for each model measures

* the firing rate (share of non-zero quantized activations, every layer, count
  weighted: :func:`navir_avsr.model.nn.quant.firing_rates`) on ``--count``
  unseen-speaker clips, clean (as ``navir avsr energy``) and at -10 dB
  machinery noise (the same clips and draws as ``navir avsr eval``);
* the energy estimate of ``navir avsr energy`` (E_SNN = MACs x firing rate x 0.9 pJ);
* with the ``akida`` extra, the AKD1000 mapping of the sparsest model that keeps
  the accuracy target.

The shipped model's -10 dB evaluation is run once and cached as
``RUNS/baseline_eval_m10.json``.  Writes ``OUT/sparsity.md``, ``OUT/sparsity.json``
and ``OUT/sparsity.png`` (accuracy against firing rate).

    python bench/sparsity.py runs/sparse --out docs/akida
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navir_avsr.data.corpus import Corpus, CorpusSpec  # noqa: E402
from navir_avsr.runtime.versions import versions  # noqa: E402
from navir_avsr.training.evaluate import sample_items  # noqa: E402

CORPUS = {"seed": 0, "train_speakers": 400, "unseen_speakers": 8, "voices": "wide", "train_sentences": 46}
CORPUS_ARGS = ["--train-speakers", "400", "--voices", "wide", "--train-sentences", "46"]
#: Allowed loss of command accuracy at -10 dB against the shipped av model (issue target), in points.
MAX_LOSS_POINTS = 0.3


def run_settings(run: Path) -> tuple[float, float]:
    """(LAMBDA, THRESHOLD_LR) of a run folder ``sparse_<LAMBDA>`` or ``sparse_<LAMBDA>_t<THRESHOLD_LR>``."""
    m = re.fullmatch(r"sparse_([0-9.e+-]+?)(?:_t([0-9.e+-]+))?", run.name)
    if m is None:
        raise ValueError(f"{run}: not a run folder of recipes/avsr_sparse.sh")
    return float(m.group(1)), float(m.group(2) or 0.0)


def run_label(run: Path) -> str:
    lam, tlr = run_settings(run)
    return f"lambda {lam:g}" + (f", threshold lr {tlr:g}" if tlr else "")


def _eval(model: str, out: Path, threads: int) -> dict:
    if not out.is_file():
        text = subprocess.run(["navir", "avsr", "eval", "--model", model, "--snr-db", "-10", *CORPUS_ARGS,
                               "--threads", str(threads), "--json", "--no-progress"], check=True,
                              capture_output=True, text=True).stdout
        tmp = out.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(out)
    return json.loads(out.read_text())


def _rate_batches(rec, corpus, items, snr_db):
    from navir_avsr.model.nn.navir import model_inputs
    from navir_avsr.speech.noise import add_noise, noise_source

    source = noise_source("machinery", "test") if snr_db is not None else None
    batches = []
    for i, it in enumerate(items):
        clip = corpus.load(it)
        if source is not None:
            clip = add_noise(clip, source, snr_db, np.random.default_rng([0, i, 0xD0]))
        batches.append(model_inputs(rec.model, [rec.features_of(clip.audio, clip.sample_rate, clip.frames)])[0])
    return batches


def measure(model: str, label: str, eval_json: dict, count: int) -> dict:
    from navir_avsr.model.nn.quant import firing_rates
    from navir_avsr.model.recognizer import Recognizer
    from navir_avsr.training.energy import estimate, sentence_features

    rec = Recognizer.load(model)
    corpus = Corpus(CorpusSpec(**CORPUS))
    items = sample_items(corpus.items("unseen"), count, 0)
    clean_batches = _rate_batches(rec, corpus, items, None)
    clean = firing_rates(rec.model, clean_batches)
    noisy = firing_rates(rec.model, _rate_batches(rec, corpus, items, -10.0))
    energy = estimate(rec.model, sentence_features(rec.features), name=label, rate_batches=clean_batches).to_dict()
    return {"label": label, "model": model, "command_accuracy_m10": eval_json["command_accuracy"],
            "wer_m10": eval_json["wer"], "n_eval": eval_json["n"], "firing_rate_clean": clean["mean"],
            "firing_rate_m10": noisy["mean"], "per_layer_clean": clean, "energy": energy}


def choose(rows: list[dict]) -> dict | None:
    """The sparsest fine-tuned row (``rows[1:]``) within MAX_LOSS_POINTS of ``rows[0]`` at -10 dB, or None."""
    base = rows[0]
    ok = [r for r in rows[1:]
          if 100 * (base["command_accuracy_m10"] - r["command_accuracy_m10"]) <= MAX_LOSS_POINTS + 1e-9]
    return min(ok, key=lambda r: r["firing_rate_clean"]) if ok else None


def sparsity_figure(rows: list[dict]):
    """Accuracy at -10 dB (%) against the clean firing rate (%), one point per row, and the two targets."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 4.8), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.09, 0.12, 0.55, 0.78))
    for r in rows:
        ax.plot(100 * r["firing_rate_clean"], 100 * r["command_accuracy_m10"], "o", label=r["label"])
    base = rows[0]
    ax.axhline(100 * base["command_accuracy_m10"] - MAX_LOSS_POINTS, color="grey", lw=0.8, ls="--",
               label=f"target: -{MAX_LOSS_POINTS} points")
    ax.axvline(50 * base["firing_rate_clean"], color="grey", lw=0.8, ls=":", label="target: half the rate")
    ax.set_xlabel("mean firing rate, clean unseen clips (%)")
    ax.set_ylabel("command accuracy at -10 dB (%)")
    ax.set_title("Sparsity-aware fine-tuning of av")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return fig


def markdown(rows: list[dict], mapping: str | None, chosen: str | None) -> str:
    from navir_avsr.training.energy import energy_table

    base = rows[0]
    lines = ["| model | firing rate clean (%) | firing rate -10 dB (%) | av's rate / this rate "
             "| command acc. -10 dB (%) | change (points) | WER -10 dB (%) | E_SNN (uJ / sentence) |", "|" + "---|" * 8]
    for r in rows:
        lines.append(f"| {r['label']} | {100 * r['firing_rate_clean']:.2f} | {100 * r['firing_rate_m10']:.2f} "
                     f"| {base['firing_rate_clean'] / r['firing_rate_clean']:.2f}x "
                     f"| {100 * r['command_accuracy_m10']:.2f} "
                     f"| {100 * (r['command_accuracy_m10'] - base['command_accuracy_m10']):+.2f} "
                     f"| {100 * r['wer_m10']:.2f} | {r['energy']['e_snn_uj']:.1f} |")
    out = ["## Accuracy against firing rate", "", "\n".join(lines), "", "![accuracy vs firing rate](sparsity.png)",
           "", "## Energy", "", energy_table([r["energy"] for r in rows])]
    out += ["", f"Chosen (sparsest within {MAX_LOSS_POINTS} points of av at -10 dB): {chosen or 'none'}"]
    if mapping:
        out += ["", "## AKD1000 mapping of the chosen model", "", mapping]
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, help="the runs folder of recipes/avsr_sparse.sh")
    ap.add_argument("--out", type=Path, default=Path("docs/akida"))
    ap.add_argument("--count", type=int, default=64, help="unseen clips for the firing rates (default 64)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    runs = sorted((p for p in args.runs.glob("sparse_*") if (p / "eval_m10.json").is_file()), key=run_settings)
    rows = [measure("av", "av (shipped)", _eval("av", args.runs / "baseline_eval_m10.json", args.threads), args.count)]
    for run in runs:
        rows.append(measure(str(run / "last.pt"), run_label(run), json.loads((run / "eval_m10.json").read_text()),
                            args.count))
    chosen = choose(rows)
    mapping = None
    if chosen is not None:
        try:
            from navir_avsr.model.nn.akida_engine import export_model, map_part, mapping_table
            from navir_avsr.model.recognizer import Recognizer

            rec = Recognizer.load(chosen["model"])
            parts = export_model(rec.model, rec.features)
            mapping = mapping_table([map_part(parts.models[p], p) for p in parts.models])
        except ImportError as exc:
            print(f"no mapping: {exc}", file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    sparsity_figure(rows).savefig(args.out / "sparsity.png", format="png", metadata={"Software": None})
    (args.out / "sparsity.md").write_text(markdown(rows, mapping, chosen and chosen["label"]))
    summary = {"rows": rows, "chosen": chosen and chosen["label"], "max_loss_points": MAX_LOSS_POINTS,
               "count": args.count, "corpus": CORPUS, "versions": versions()}
    (args.out / "sparsity.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(markdown(rows, mapping, chosen and chosen["label"]))


if __name__ == "__main__":
    main()
