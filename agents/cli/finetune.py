"""``navir avsr finetune``: adapt a model to a few new speakers and print held-out accuracy before and after."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .corpus import UserError, _count, _positive_int, _snr

__all__ = ["add_command"]


def add_command(asub: argparse._SubParsersAction) -> None:
    """Register ``finetune`` on ``navir avsr``'s sub-parsers."""
    f = asub.add_parser("finetune", help="adapt a model to new speakers with K clips each; held-out accuracy "
                                         "before and after")
    f.add_argument("--model", default="av", help="shipped name (av, audio, video) or a .pt path (default av)")
    f.add_argument("--corpus", required=True, metavar="SPEC",
                   help="the new speakers: a folder written by 'navir corpus import', or grid:ROOT")
    f.add_argument("--out", type=Path, required=True, help="run folder: last.pt (the adapted model), finetune.json")
    f.add_argument("--clips-per-speaker", type=_count, default=20, metavar="K",
                   help="clips of each speaker trained on; the others are held out (default 20; 0: evaluate only)")
    f.add_argument("--heldout-per-speaker", type=_positive_int, default=None, metavar="H",
                   help="hold out only this many clips of each speaker (default: all but the K), so runs with "
                        "different K score the same clips")
    f.add_argument("--split", default="all", help="corpus split the speakers' clips come from (default all)")
    f.add_argument("--steps", type=_positive_int, default=100, help="optimizer steps (default 100)")
    f.add_argument("--lr", type=float, default=3e-4, help="peak learning rate (default 3e-4)")
    f.add_argument("--batch", type=_positive_int, default=8)
    f.add_argument("--noise-train", choices=("clean", "noisy"), default="noisy",
                   help="machinery-noise augmentation while adapting (default noisy, as the shipped models)")
    f.add_argument("--noise", default="machinery", help="augmentation and evaluation noise (default machinery)")
    f.add_argument("--snr-db", type=_snr, default=None, help="SNR of the held-out evaluation (default: clean)")
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--threads", type=_positive_int, default=2)
    f.add_argument("--cache", type=Path, default=None, help="cache root for GRID crops")
    f.add_argument("--no-progress", action="store_true")
    f.set_defaults(func=_cmd_finetune)


def _cmd_finetune(args: argparse.Namespace) -> int:
    from navir_avsr.data.corpora import CorpusError, open_corpus
    from navir_avsr.training.finetune import FinetuneConfig, finetune
    from navir_avsr.model.modelio import load_model_file
    from navir_avsr.model.recognizer import ModelFileError, model_path
    from navir_avsr.speech.noise import noise_source

    try:
        modality = load_model_file(model_path(args.model))["config"]["model"]["modality"]
        noise_source(args.noise)
        cfg = FinetuneConfig(model=args.model, out=str(args.out), clips_per_speaker=args.clips_per_speaker,
                             heldout_per_speaker=args.heldout_per_speaker, split=args.split, steps=args.steps,
                             lr=args.lr, batch=args.batch, noise_train=args.noise_train, noise=args.noise,
                             eval_snr_db=args.snr_db, seed=args.seed, threads=args.threads)
        corpus = open_corpus(args.corpus, cache_dir=args.cache, needs_video=modality != "audio")
        result = finetune(cfg, corpus, progress=not args.no_progress,
                          log=lambda m: print(m, file=sys.stderr, flush=True))
    except (ModelFileError, CorpusError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    keys = ("command_accuracy", "wer", "sentence_accuracy", "n")
    print(json.dumps({"model": result["model"], "model_sha256": result["model_sha256"],
                      "finetuned": result["finetuned"], "speakers": result["speakers"],
                      "train_clips": result["train_clips"], "heldout_clips": result["heldout_clips"],
                      "steps": result["steps"], "before": {k: result["before"][k] for k in keys},
                      "after": {k: result["after"][k] for k in keys}, "wall_s": result["wall_s"],
                      "report": str(args.out / "finetune.json")}))
    return 0
