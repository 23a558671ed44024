"""The paper's NAVIR result tables, measured: Markdown table + accuracy-vs-SNR PNG.

Rows (paper Section V): clean-trained audio, noisy-trained audio, video,
noisy-trained audio + video, clean-trained audio + video.  Columns: clean and
-10 dB noisy test, each WER / command accuracy, for the float and the QAT
model.  A row or variant with no model is printed as "not trained": nothing
is filled in from elsewhere.  The paper's own QAT figures (docs/reference.md
section 5; NAVIR corpus, 2 speakers, 80/20 sentence split, so not the same test) are
printed in a second table for comparison.

The plot draws command accuracy against SNR (-20..+10 dB) for the audio,
video and audio-video models, with matplotlib (:func:`snr_curves_figure`).
The video model reads no audio, so its curve is measured once, on clean
clips, and drawn flat (marked so in the legend).

On a GRID corpus (``--corpus grid:ROOT``, models trained on GRID) the report
takes the paper's GRID layout instead: the same rows, WER only (GRID
sentences carry no robot command), on LipNet's unseen-speaker split, beside
the paper's GRID QAT figures (:data:`PAPER_GRID_QAT`); the plot draws
sentence accuracy.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

__all__ = ["ROWS", "VARIANTS", "PAPER_QAT", "PAPER_GRID_QAT", "row_of_card", "markdown_table", "paper_table",
           "grid_table", "paper_grid_table", "snr_curves_figure", "plot_snr_curves", "make_report"]

ROWS: tuple[tuple[str, str], ...] = (
    ("audio_clean", "Clean audio"),
    ("audio_noisy", "Noisy audio"),
    ("video", "Video"),
    ("av_noisy", "Noisy audio + video"),
    ("av_clean", "Clean audio + video"),
)
VARIANTS = ("float", "qat")
NOISY_SNR_DB = -10.0

#: The paper's QAT NAVIR results: row -> {"clean": (WER %, cmd acc %), "noisy": ...}; None: not reported.
PAPER_QAT: Mapping[str, Mapping[str, tuple[float, float] | None]] = {
    "audio_clean": {"clean": None, "noisy": (98.7, 0.0)},
    "audio_noisy": {"clean": (12.1, 77.5), "noisy": (43.1, 47.9)},
    "video": {"clean": (0.7, 100.0), "noisy": (0.7, 100.0)},
    "av_noisy": {"clean": (0.6, 98.6), "noisy": (1.5, 98.6)},
    "av_clean": {"clean": None, "noisy": None},
}

#: The paper's QAT GRID results on unseen speakers: row -> {"clean": WER %, "noisy": WER %}; None: not
#: reported.  Noisy-trained audio + video 14.0 and noisy-trained audio 22.5 on the noisy test; video
#: 35.3 (it hears nothing, so both columns).
PAPER_GRID_QAT: Mapping[str, Mapping[str, float | None]] = {
    "audio_clean": {"clean": None, "noisy": None},
    "audio_noisy": {"clean": None, "noisy": 22.5},
    "video": {"clean": 35.3, "noisy": 35.3},
    "av_noisy": {"clean": None, "noisy": 14.0},
    "av_clean": {"clean": None, "noisy": None},
}


#: The conditions of the fusion table: (label, noise, SNR dB or None, RT60 s or None, camera fault or None).
#: The audio-visual model must score at least the better of audio and video in every one.
CONDITIONS: tuple[tuple[str, str, float | None, float | None, str | None], ...] = (
    ("clean", "machinery", None, None, None),
    ("machinery -10 dB", "machinery", -10.0, None, None),
    ("machinery -15 dB", "machinery", -15.0, None, None),
    ("babble -5 dB", "babble", -5.0, None, None),
    ("pink -5 dB", "pink", -5.0, None, None),
    ("room RT60 0.6 s", "machinery", None, 0.6, None),
    ("room 0.6 s + machinery -10 dB", "machinery", -10.0, 0.6, None),
    ("lips blurred, clean audio", "machinery", None, None, "blur"),
    ("lips occluded, clean audio", "machinery", None, None, "occlusion"),
    ("frames dropped, clean audio", "machinery", None, None, "drop"),
    ("face turned 30 deg, clean audio", "machinery", None, None, "turn"),
    ("lips frozen, clean audio", "machinery", None, None, "frozen"),
    ("camera lost, clean audio", "machinery", None, None, "lost"),
)
FUSION_ROWS: tuple[tuple[str, str], ...] = (("audio_noisy", "audio"), ("video", "video"), ("av_noisy", "av"))


def conditions_table(results: Mapping[str, Mapping[str, dict]]) -> str:
    """results[condition label][audio|video|av] -> evaluate() dict, as Markdown with an "av >= max" column."""
    lines = ["| condition | audio Cmd % | video Cmd % | av Cmd % | av >= max(audio, video) |", "|---|---|---|---|---|"]
    for label, *_ in CONDITIONS:
        row = results.get(label)
        if not row:
            continue
        acc = {k: (row[k]["command_accuracy"] if k in row else None) for k in ("audio", "video", "av")}
        cells = ["-" if v is None else f"{100 * v:.1f}" for v in acc.values()]
        others = [v for k, v in acc.items() if k != "av" and v is not None]
        if acc["av"] is None or not others:
            verdict = "-"
        else:
            verdict = "yes" if acc["av"] >= max(others) else f"**no** ({100 * (acc['av'] - max(others)):+.1f})"
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {verdict} |")
    return "\n".join(lines)


def row_of_card(modality: str, noise_train: str | None) -> str:
    """The table row a model belongs to, from its modality and training noise."""
    if modality == "video":
        return "video"
    return f"{modality}_{noise_train or 'clean'}"


def _cell(r: dict | None) -> str:
    if r is None:
        return "not trained | not trained"
    return f"{100 * r['wer']:.1f} | {100 * r['command_accuracy']:.1f}"


def markdown_table(results: Mapping[str, Mapping[str, Mapping[str, dict]]], n_note: str = "") -> str:
    """results[row][variant][condition] -> evaluate() dict; condition ``clean`` or ``noisy``."""
    head = ("| Model | Float clean WER % | Float clean Cmd % | Float -10 dB WER % | Float -10 dB Cmd % "
            "| QAT clean WER % | QAT clean Cmd % | QAT -10 dB WER % | QAT -10 dB Cmd % |")
    lines = [head, "|" + "---|" * 9]
    for key, label in ROWS:
        cells = []
        for v in VARIANTS:
            for cond in ("clean", "noisy"):
                cells.append(_cell(results.get(key, {}).get(v, {}).get(cond)))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if n_note:
        lines.append("")
        lines.append(n_note)
    return "\n".join(lines)


def grid_table(results: Mapping[str, Mapping[str, Mapping[str, dict]]], n_note: str = "") -> str:
    """The GRID layout of :func:`markdown_table`: WER only, per variant and condition."""
    lines = ["| Model | Float clean WER % | Float -10 dB WER % | QAT clean WER % | QAT -10 dB WER % |",
             "|" + "---|" * 5]
    for key, label in ROWS:
        cells = []
        for v in VARIANTS:
            for cond in ("clean", "noisy"):
                r = results.get(key, {}).get(v, {}).get(cond)
                cells.append("not trained" if r is None else f"{100 * r['wer']:.1f}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if n_note:
        lines += ["", n_note]
    return "\n".join(lines)


def paper_grid_table() -> str:
    """The paper's QAT GRID figures (unseen speakers) in the layout of :func:`grid_table` (QAT columns only)."""
    lines = ["| Model (paper, QAT) | clean WER % | -10 dB WER % |", "|---|---|---|"]
    for key, label in ROWS:
        cells = ["not reported" if PAPER_GRID_QAT[key][c] is None else f"{PAPER_GRID_QAT[key][c]:.1f}"
                 for c in ("clean", "noisy")]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paper_table() -> str:
    """The paper's QAT NAVIR figures in the same layout (QAT columns only)."""
    lines = ["| Model (paper, QAT) | clean WER % | clean Cmd % | -10 dB WER % | -10 dB Cmd % |",
             "|---|---|---|---|---|"]
    for key, label in ROWS:
        cells = []
        for cond in ("clean", "noisy"):
            p = PAPER_QAT[key][cond]
            cells += ["not reported", "not reported"] if p is None else [f"{p[0]:.1f}", f"{p[1]:.1f}"]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


#: Line colours of the SNR plot, in curve order (repeating).
_CURVE_COLOURS = ("#1e50c8", "#288c28", "#d21e1e", "#a0288c", "#c88c00")
_DEFAULT_TITLE = "Command accuracy vs SNR (unseen speakers, machinery noise)"
_DEFAULT_YLABEL = "command accuracy (%)"


def snr_curves_figure(curves: Mapping[str, Sequence[tuple[float, float]]], title: str = _DEFAULT_TITLE,
                      ylabel: str = _DEFAULT_YLABEL):
    """The figure :func:`plot_snr_curves` saves, as a :class:`matplotlib.figure.Figure` (Agg canvas).

    One axes, x = SNR (dB) over at least -20..+10 with ticks every 5 dB, y = accuracy in %
    (0..100). One line per curve, in ``curves`` order: its points sorted by SNR,
    x = snr_db, y = 100 * accuracy, circle markers, labelled with the curve's key in the legend.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    # 900 x 580 px; fixed axes margins (no automatic layout), so the same data give the same picture.
    W, H, L, R, T, B = 900, 580, 80, 230, 70, 70
    fig = Figure(figsize=(W / 100, H / 100), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((L / W, B / H, (W - L - R) / W, (H - T - B) / H))
    xs = [x for c in curves.values() for x, _ in c] or [-20, 10]
    x0, x1 = min(min(xs), -20.0), max(max(xs), 10.0)
    pad = 0.03 * (x1 - x0)  # room for the markers at the end points
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(-3, 103)
    ax.set_xticks(np.arange(x0, x1 + 1e-9, 5))
    ax.set_yticks(range(0, 101, 20))
    ax.grid(True, color="#e1e1e1", linewidth=1)
    ax.set_axisbelow(True)
    ax.set_xlabel("SNR (dB)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=11, loc="left")
    for i, (label, pts) in enumerate(curves.items()):
        pts = sorted(pts)
        ax.plot([x for x, _ in pts], [100 * y for _, y in pts], color=_CURVE_COLOURS[i % len(_CURVE_COLOURS)],
                linewidth=2, marker="o", markersize=6, label=label)
    if curves:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False, fontsize=9)
    return fig


def plot_snr_curves(curves: Mapping[str, Sequence[tuple[float, float]]], path: str | os.PathLike,
                    title: str = _DEFAULT_TITLE, ylabel: str = _DEFAULT_YLABEL) -> Path:
    """Draw ``curves[label] = [(snr_db, accuracy 0..1), ...]`` with matplotlib to the PNG ``path``.

    The figure is :func:`snr_curves_figure`; the same curves give the same bytes (fixed size
    and layout, no version stamp). The folder is created. Returns ``path``.
    """
    fig = snr_curves_figure(curves, title=title, ylabel=ylabel)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=fig.dpi, metadata={"Software": None})  # no version stamp
    return path


def make_report(models: Mapping[str, str], corpus, out: str | os.PathLike, *, count: int | None = 200,
                snrs: Sequence[float] = (-20, -15, -10, -5, 0, 5, 10), noise: str = "machinery", seed: int = 0,
                curve_models: Mapping[str, str] | None = None, progress: bool = False,
                log: Callable[[str], None] = lambda s: None, conditions: bool = True) -> dict:
    """Evaluate every given model and write ``report.md``, ``results.json`` and ``snr_curves.png`` to ``out``.

    Args:
        models: ``"row/variant" -> model name or path``, e.g. ``{"av_noisy/qat": "av"}``.
        curve_models: ``label -> model`` for the SNR plot (default: the QAT model, else
            the float one, of the audio_noisy, video and av_noisy rows that are given).
        conditions: on NAVIR corpora, also measure the audio, video and audio-visual models
            (QAT, else float) under every one of :data:`CONDITIONS` and write the fusion
            table with its "av >= max(audio, video)" column.
        corpus: any :class:`navir_avsr.data.corpora.ClipCorpus`; a GRID one gives the GRID layout
            (see the module docstring), and every model must decode the corpus's grammar.

    Raises:
        ValueError: a bad slot, or a model whose grammar is not the corpus's.
    """
    from navir_avsr.lang.grammar import GRID, NAVIR
    from navir_avsr.model.recognizer import Recognizer
    from navir_avsr.runtime.versions import versions

    from .evaluate import evaluate

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    valid = {k for k, _ in ROWS}
    grammar = getattr(corpus, "grammar", NAVIR)
    grid = grammar is GRID
    results: dict = {}
    cache: dict = {}

    def run(model: str, snr: float | None, rec=None) -> dict:
        key = (model, snr)
        if key not in cache:
            rec = rec or Recognizer.load(model)
            cache[key] = evaluate(rec, corpus, split="unseen", snr_db=snr, noise=noise, count=count, seed=seed,
                                  progress=progress)
            log(f"{model} snr={snr}: cmd {cache[key]['command_accuracy']:.4f} wer {cache[key]['wer']:.4f}")
        return cache[key]

    for spec, model in models.items():
        row, _, variant = spec.partition("/")
        if row not in valid or variant not in VARIANTS:
            raise ValueError(f"bad report slot {spec!r}: expected ROW/VARIANT with ROW in {sorted(valid)} "
                             f"and VARIANT in {VARIANTS}")
        rec = Recognizer.load(model)
        if rec.grammar is not grammar:
            raise ValueError(f"model {model!r} decodes the {rec.grammar.name} grammar; the corpus speaks "
                             f"{grammar.name}")
        clean = run(model, None, rec)
        # A video-only model hears nothing: its noisy-test figure is its clean one, measured once.
        noisy = clean if not rec.needs_audio else run(model, NOISY_SNR_DB, rec)
        results.setdefault(row, {})[variant] = {"clean": clean, "noisy": noisy}
    if curve_models is None:
        curve_models = {}
        for row, label in (("audio_noisy", "audio (noisy-trained)"), ("video", "video"), ("av_noisy", "audio + video")):
            for variant in VARIANTS[::-1]:  # QAT first, else float (labelled so)
                if variant in results.get(row, {}):
                    curve_models[label + ("" if variant == "qat" else " [float]")] = models[f"{row}/{variant}"]
                    break
    curves: dict = {}
    for label, model in curve_models.items():
        rec = Recognizer.load(model)
        if not rec.needs_audio:
            acc = run(model, None, rec)["command_accuracy"]
            curves[f"{label} (no audio: flat)"] = [(float(s), acc) for s in snrs]
        else:
            curves[label] = [(float(s), run(model, float(s), rec)["command_accuracy"]) for s in snrs]
    fusion: dict = {}
    fusion_models = {}
    for row, short in FUSION_ROWS:
        for variant in VARIANTS[::-1]:
            if f"{row}/{variant}" in models:
                fusion_models[short] = models[f"{row}/{variant}"]
                break
    skipped: dict = {}
    if not grid and conditions and len(fusion_models) >= 2:
        from navir_avsr.speech.noise import noise_source

        for label, cnoise, snr, rt60, fault in CONDITIONS:
            try:
                noise_source(cnoise, "test")
            except ValueError as exc:  # e.g. babble without flite: say so, measure the rest
                skipped[label] = str(exc)
                log(f"condition {label}: skipped ({exc})")
                continue
            for short, model in fusion_models.items():
                rec = Recognizer.load(model)
                if not rec.needs_audio and fault is None:
                    r = run(model, None, rec)  # no audio, intact lips: the clean figure
                elif not rec.needs_video and fault is not None and snr is None and rt60 is None:
                    r = run(model, None, rec)  # no lips: a camera fault changes nothing
                elif fault is None and rt60 is None and cnoise == noise:
                    r = run(model, snr, rec)  # a cell the main table measured already
                else:
                    r = evaluate(rec, corpus, split="unseen", snr_db=snr, noise=cnoise, count=count, seed=seed,
                                 reverb=rt60, video_degrade=fault, progress=progress)
                fusion.setdefault(label, {})[short] = r
            log(f"condition {label}: "
                + ", ".join(f"{k} {v['command_accuracy']:.3f}" for k, v in fusion[label].items()))
    n = sorted({r["n"] for r in cache.values()})
    split_name = "LipNet's unseen-speaker split (test speakers s1, s2, s20, s22)" if grid else "Unseen-speaker split"
    note = (f"{split_name}, n = {', '.join(map(str, n))} clips per cell (seeded sample), machinery noise "
            f"({noise}, test seed family) at -10 dB for the noisy column. "
            "'not trained': no model was given for that slot.")
    if grid:
        md = ["# GRID recognizer results (measured)", "", grid_table(results, note), "",
              "## The paper's figures (QAT, GRID, unseen speakers)", "", paper_grid_table(), "",
              "![sentence accuracy vs SNR](snr_curves.png)", ""]
    else:
        md = ["# NAVIR recognizer results (measured)", "", markdown_table(results, note), "",
              "## The paper's figures (QAT, its NAVIR corpus: 2 speakers, 80/20 sentence split)", "", paper_table(), "",
              "![command accuracy vs SNR](snr_curves.png)", ""]
        if fusion:
            md += ["## Fusion: audio + video against the better stream, condition by condition", "",
                   "Models: " + ", ".join(f"{k} = `{v}`" for k, v in fusion_models.items()) +
                   f"; unseen speakers, same clips in every cell (n = {count or 'all'}); noise and rooms from the "
                   "test seed family; camera faults as in docs/avsr/voices.md.", "", conditions_table(fusion), ""]
            md += [f"Not measured: {label} ({why})." for label, why in skipped.items()] + ([""] if skipped else [])
    md.append("Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()))
    (out / "report.md").write_text("\n".join(md) + "\n")
    if curves:
        if grid:
            plot_snr_curves(curves, out / "snr_curves.png", ylabel="sentence accuracy (%)",
                            title="GRID sentence accuracy vs SNR (unseen speakers, machinery noise)")
        else:
            plot_snr_curves(curves, out / "snr_curves.png")
    blob = {"models": dict(models), "layout": "grid" if grid else "navir", "table": results, "curves": curves,
            "conditions": fusion, "conditions_skipped": skipped,
            "count": count, "noise": noise, "seed": seed}
    (out / "results.json").write_text(json.dumps(blob, indent=2, default=str) + "\n")
    return blob
