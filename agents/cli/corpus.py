"""``navir corpus ...`` sub-commands (speech corpora).

Heavy imports happen inside the handlers so that ``navir --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from navir_avsr.speech.speakers import VOICE_SETS

__all__ = ["UserError", "add_commands", "noise_help", "rt60_arg", "add_condition_args"]


class UserError(Exception):
    """A problem with what the user asked for, reported without a traceback."""


def _snr(text: str) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"SNR must be a number of dB, got {text!r}") from exc
    if math.isnan(value):
        raise argparse.ArgumentTypeError("SNR must not be NaN")
    return value


def noise_help() -> str:
    """The ``--noise`` help of every command: the names :func:`.speech.noise.noise_source` takes, or a path."""
    from navir_avsr.speech.noise import NOISE_NAMES

    return (f"{', '.join(NOISE_NAMES)} ('machinery' mixes the machinery classes, 'babble' is synthetic "
            f"talkers), or a path to a WAV file, a folder of WAVs or an UrbanSound8K folder (default machinery)")


def rt60_arg(text: str) -> float:
    """argparse type of ``--reverb``: an RT60 in seconds (:func:`navir_avsr.speech.room.check_rt60`)."""
    from navir_avsr.speech.room import RoomError, check_rt60

    try:
        return check_rt60(text)
    except RoomError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_condition_args(p: argparse.ArgumentParser, *, video_degrade: bool = False) -> None:
    """Add ``--reverb RT60`` (and with ``video_degrade``, ``--video-degrade KIND``) to a parser.

    Both are checked by argparse (a bad value exits 2 before any work) and default
    to None: dry speech, clean lips.
    """
    from navir_avsr.speech.camera import DEGRADATIONS
    from navir_avsr.speech.room import RT60_RANGE

    p.add_argument("--reverb", type=rt60_arg, default=None, metavar="RT60",
                   help=f"reverberate the clean speech in a room drawn per clip with this RT60 in seconds "
                        f"({RT60_RANGE[0]:g}-{RT60_RANGE[1]:g}), before the noise is mixed (default: dry)")
    if video_degrade:
        p.add_argument("--video-degrade", choices=DEGRADATIONS, default=None, metavar="KIND",
                       help=f"camera fault on the lip frames of each clip: {', '.join(DEGRADATIONS)} "
                            f"(default: none)")


def _int_at_least(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from exc
    if value < minimum:
        raise argparse.ArgumentTypeError(f"expected at least {minimum}, got {value}")
    return value


def _positive_int(text: str) -> int:
    """A whole number >= 1."""
    return _int_at_least(text, 1)


def _count(text: str) -> int:
    """A whole number >= 0."""
    return _int_at_least(text, 0)


def _add_spec_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("corpus")
    g.add_argument("--corpus-seed", type=int, default=0,
                   help="corpus seed: speakers, held-out sentences, clip randomness (default 0)")
    g.add_argument("--train-speakers", type=_positive_int, default=20, help="training-speaker pool size (default 20)")
    g.add_argument("--unseen-speakers", type=_positive_int, default=8, help="unseen-speaker pool size (default 8)")
    g.add_argument("--voices", choices=VOICE_SETS, default="espeak",
                   help="training voices: espeak (espeak-ng only) or wide (espeak-ng and flite, wider pitch and "
                        "tempo; needs flite); default espeak")
    g.add_argument("--train-sentences", type=_count, default=0,
                   help="sentences per training speaker, spread evenly over the grammar (default 0: all)")
    g.add_argument("--cache", type=Path, default=None, help="cache root (default $NAVIR_CACHE or ~/.cache/navir)")


def _corpus(args: argparse.Namespace):
    from navir_avsr.data.corpus import Corpus, CorpusSpec

    spec = CorpusSpec(seed=args.corpus_seed, train_speakers=args.train_speakers, unseen_speakers=args.unseen_speakers,
                      voices=args.voices, train_sentences=args.train_sentences)
    return Corpus(spec, cache_dir=args.cache)


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Register ``corpus`` and its sub-commands on the top-level parser."""
    corpus = sub.add_parser("corpus", help="build, inspect and export synthetic audio-visual command corpora")
    csub = corpus.add_subparsers(dest="corpus_command", metavar="ACTION", required=True)

    build = csub.add_parser("build", help="synthesise and cache every clip (resumes an interrupted build)")
    _add_spec_args(build)
    build.add_argument("--split", default=None, help="build only this split (train, test, unseen, overlapped)")
    build.add_argument("--protocol", default="unseen", choices=("unseen", "overlapped"))
    build.add_argument("--workers", type=_positive_int, default=None, help="processes (default: all cores)")
    build.set_defaults(func=_cmd_build)

    info = csub.add_parser("info", help="print a corpus's speakers, split sizes and cache state as JSON")
    _add_spec_args(info)
    info.set_defaults(func=_cmd_info)

    export = csub.add_parser("export", help="write clips with noise as WAV + MP4 + .align + manifest.jsonl")
    _add_spec_args(export)
    export.add_argument("--split", default="test", help="train, test, unseen or overlapped (default test)")
    export.add_argument("--protocol", default="unseen", choices=("unseen", "overlapped"))
    export.add_argument("--count", type=_positive_int, required=True, help="number of clips")
    export.add_argument("--out", type=Path, required=True, help="output folder")
    export.add_argument("--snr-db", type=_snr, default=None, help="mix noise at this SNR in dB (default: clean)")
    export.add_argument("--noise", default="machinery", help=noise_help())
    add_condition_args(export)
    export.add_argument("--seed", type=int, default=0, help="which clips, and which noise realisations (default 0)")
    export.set_defaults(func=_cmd_export)

    from .recordings import add_commands as add_recording_commands

    add_recording_commands(csub)  # import, record: users' own recordings


def _cmd_build(args: argparse.Namespace) -> int:
    corpus = _corpus(args)
    items = None if args.split is None else _items(corpus, args.split, args.protocol)
    t0 = time.perf_counter()
    n = corpus.build(items, workers=args.workers)
    total = len(corpus.all_items() if items is None else items)
    print(json.dumps({"corpus": str(corpus.root), "synthesised": n, "clips": total, "seconds": round(time.perf_counter() - t0, 2)}))
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    corpus = _corpus(args)
    splits = {}
    for protocol in ("unseen", "overlapped"):
        for split in ("train", "test"):
            items = corpus.items(split, protocol)
            splits[f"{protocol}/{split}"] = {"clips": len(items), "cached": len(items) - len(corpus.missing(items))}
    print(json.dumps({
        "corpus": str(corpus.root),
        "spec": corpus.spec.__dict__,
        "speakers": {pool: [s.id for s in sp] for pool, sp in corpus.speakers.items()},
        "splits": splits,
    }, indent=2, default=list))
    return 0


def _items(corpus, split: str, protocol: str):
    try:
        return corpus.items(split, protocol)
    except ValueError as exc:
        raise UserError(str(exc)) from exc


def _cmd_export(args: argparse.Namespace) -> int:
    from navir_avsr.data.export import export_split
    from navir_avsr.speech.noise import noise_source

    corpus = _corpus(args)
    items = _items(corpus, args.split, args.protocol)
    if args.count > len(items):
        raise UserError(f"split {args.split!r} holds {len(items)} clips; cannot export {args.count}")
    if args.snr_db is not None:
        try:  # check the noise spec before any work starts
            noise_source(args.noise)
        except ValueError as exc:
            raise UserError(str(exc)) from exc
    manifest = export_split(
        corpus, args.split, args.count, args.out, protocol=args.protocol,
        snr_db=args.snr_db, noise=args.noise, seed=args.seed, reverb=args.reverb,
    )
    print(json.dumps({"manifest": str(manifest), "clips": args.count, "contact_sheet": str(args.out / "contact_sheet.png")}))
    return 0
