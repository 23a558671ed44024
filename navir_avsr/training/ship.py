"""Turn a training checkpoint into a shipped model: ``models/<name>.pt`` + ``<name>.json`` card.

Float models ship fp16 weights (half the size).  Quantized (QAT) models ship
fp32: their integer weights and steps are rounded from the float ones, and
fp16 storage moves enough of those roundings to cost accuracy (measured on the
video model: 95.0 % of 300 unseen clips from the fp32 file, 93.0 % from fp16;
docs/avsr/recipe.md).

The card records what a reader needs to trust or redo the model: the
training commands, corpus seed and split, the training config, wall time
(summed over the run logs, resumed segments included), the versions, the
file size, and metrics measured by :func:`navir_avsr.training.evaluate.evaluate` *on
the shipped file* (not on the fp32 checkpoint).

    navir avsr ship CHECKPOINT NAME --log RUN/log.jsonl [--log ...] --command "..." [--count N]
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

__all__ = ["CARD_CONDITIONS", "wall_time_s", "ships_half", "ship_model", "measure", "ship"]

#: The SNRs (dB; None = clean) a card's metrics are measured at, unless :func:`ship` is told others.
CARD_CONDITIONS: tuple[float | None, ...] = (None, -10.0, -15.0)


def wall_time_s(log: str | os.PathLike) -> float:
    """Training wall time of a run log: per segment (start .. last line), summed over resumes."""
    total, seg_start, last = 0.0, None, None
    for line in Path(log).read_text().splitlines():
        row = json.loads(line)
        if row.get("event") == "start":
            if seg_start is not None and last is not None:
                total += last - seg_start
            seg_start = row["time"]
        last = row["time"]
    if seg_start is not None and last is not None:
        total += last - seg_start
    return total


def ships_half(config: dict) -> bool:
    """Whether a model of this config ships fp16 weights (float models) rather than fp32 (QAT models)."""
    return not config.get("quant")


def ship_model(checkpoint: str | os.PathLike, name: str, *, dest: str | os.PathLike | None = None) -> Path:
    """Write the checkpoint's weights and config as ``<dest>/<name>.pt`` (fp16 unless quantized); returns the path."""
    from navir_avsr.model.modelio import build_model, load_model_file, save_model_file
    from navir_avsr.model.recognizer import models_dir

    blob = load_model_file(checkpoint)
    model = build_model(blob, source=str(checkpoint))
    out = Path(dest or models_dir()) / f"{name}.pt"
    return save_model_file(out, model, blob["config"], half=ships_half(blob["config"]))


def measure(model_path: str | os.PathLike, corpus, conditions: Sequence[float | None], count: int | None,
            seed: int = 0, noise: str = "machinery") -> list[dict]:
    from navir_avsr.model.recognizer import Recognizer

    from .evaluate import evaluate

    rec = Recognizer.load(model_path)
    out = []
    for snr in conditions:
        r = evaluate(rec, corpus, split="unseen", snr_db=snr, noise=noise, count=count, seed=seed)
        out.append({k: r[k] for k in ("wer", "command_accuracy", "sentence_accuracy", "n", "rejected", "fallbacks",
                                      "split", "snr_db", "noise", "seed", "seconds")})
    return out


def ship(checkpoint: str | os.PathLike, name: str, *, logs: Sequence[str | os.PathLike] = (),
         commands: Sequence[str] = (), recipe: str | None = None, count: int | None = None,
         conditions: Sequence[float | None] = CARD_CONDITIONS, dest: str | os.PathLike | None = None) -> dict:
    """Ship a checkpoint as ``<dest>/<name>.pt`` (:func:`ship_model`) and write its card ``<name>.json`` beside it.

    The card's metrics are measured on the shipped file (:func:`measure`): the
    unseen-speaker clips of the checkpoint's own corpus (its train config's
    seed, pools, voices and sentences), ``count`` per condition (None: all), at
    each SNR of ``conditions`` (None: clean). ``logs`` are the run logs whose
    wall times the card sums (:func:`wall_time_s`), ``commands`` the training
    commands in order, ``recipe`` the one command that redoes every stage.

    Returns:
        ``{"model", "card", "bytes", "metrics"}``: the two paths (as strings), the
        model file's size and the card's metrics.
    """
    from navir_avsr.data.corpus import Corpus, CorpusSpec
    from navir_avsr.model.modelio import load_model_file
    from navir_avsr.runtime.versions import versions

    ck = load_model_file(checkpoint)
    tc = ck["extra"].get("train_config", {})
    path = ship_model(checkpoint, name, dest=dest)
    corpus = Corpus(CorpusSpec(seed=tc.get("corpus_seed", 0), train_speakers=tc.get("train_speakers", 20),
                               unseen_speakers=tc.get("unseen_speakers", 8), voices=tc.get("voices", "espeak"),
                               train_sentences=tc.get("train_sentences", 0)))
    metrics = measure(path, corpus, list(conditions), count)
    walls = {str(p): round(wall_time_s(p), 1) for p in logs}
    card = {
        "name": name, "file": path.name, "file_bytes": path.stat().st_size,
        "weights": f"{'fp16' if ships_half(ck['config']) else 'fp32'} state dict",
        "modality": ck["config"]["model"]["modality"], "quant": ck["config"].get("quant"),
        "params": int(sum(v.numel() for k, v in ck["state_dict"].items() if "running" not in k and "act_max" not in k
                          and "num_batches" not in k)),
        "recipe": recipe, "train_commands": list(commands), "train_config": tc, "steps": ck["extra"].get("step"),
        "train_wall_s": walls, "train_wall_s_total": round(sum(walls.values()), 1),
        "corpus": {"seed": corpus.spec.seed, "fingerprint": corpus.spec.fingerprint,
                   "train_speakers": corpus.spec.train_speakers, "unseen_speakers": corpus.spec.unseen_speakers,
                   "voices": corpus.spec.voices, "train_sentences": corpus.spec.train_sentences,
                   "train_split": "unseen/train minus the validation clips", "test_split": "unseen (unseen speakers)"},
        "metrics": metrics, "metrics_measured_with": "navir_avsr.training.evaluate.evaluate on this shipped file",
        "versions": versions(), "config": ck["config"],
    }
    card_path = path.with_suffix(".json")
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    return {"model": str(path), "card": str(card_path), "bytes": path.stat().st_size, "metrics": metrics}
