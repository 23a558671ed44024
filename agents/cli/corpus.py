"""``navir corpus ...``: build, info and export synthetic corpora; import and record users' own recordings.

Heavy imports (the synthesiser, OpenCV, PyAV, sounddevice) happen inside the
handlers so that ``navir --help`` stays fast. Bad input raises
:class:`agents.cli.args.UserError` (printed without a traceback by the ``navir`` command).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from navir_avsr.media.spec import SAMPLE_RATE

from .args import (
    NavirParser,
    SubCommands,
    UserError,
    add_backend_args,
    add_condition_args,
    add_corpus_args,
    backend_of,
    check_noise,
    corpus_of,
    noise_help,
    positive_int,
    snr,
)

__all__ = ["add_commands"]


def add_commands(sub: SubCommands) -> None:
    """Register ``corpus`` and its actions on the top-level ``navir`` parser."""
    corpus = sub.add_parser("corpus", help="build, inspect and export synthetic audio-visual command corpora")
    csub = corpus.add_subparsers(dest="corpus_command", metavar="ACTION", required=True)

    build = csub.add_parser("build", help="synthesise and cache every clip (resumes an interrupted build)")
    add_corpus_args(build)
    build.add_argument("--split", default=None, help="build only this split (train, test, unseen, overlapped)")
    build.add_argument("--protocol", default="unseen", choices=("unseen", "overlapped"))
    build.add_argument("--workers", type=positive_int, default=None,
                       help="processes (default: all cores), or with --backend ray actors (default: the cluster's "
                            "CPUs; they synthesise, this process writes the cache)")
    add_backend_args(build)
    build.set_defaults(func=_cmd_build)

    info = csub.add_parser("info", help="print a corpus's speakers, split sizes and cache state as JSON")
    add_corpus_args(info)
    info.set_defaults(func=_cmd_info)

    export = csub.add_parser("export", help="write clips with noise as WAV + MP4 + .align + manifest.jsonl")
    add_corpus_args(export)
    export.add_argument("--split", default="test", help="train, test, unseen or overlapped (default test)")
    export.add_argument("--protocol", default="unseen", choices=("unseen", "overlapped"))
    export.add_argument("--count", type=positive_int, required=True, help="number of clips")
    export.add_argument("--out", type=Path, required=True, help="output folder")
    export.add_argument("--snr-db", type=snr, default=None, numbers=True,
                        help="mix noise at this SNR in dB, or 'clean' (default: clean)")
    export.add_argument("--noise", default="machinery", help=noise_help())
    add_condition_args(export)
    export.add_argument("--seed", type=int, default=0, help="which clips, and which noise realisations (default 0)")
    export.add_argument("--resume", action="store_true",
                        help="keep the clips an unfinished export into --out listed (manifest.jsonl.partial) and "
                             "export the rest")
    export.set_defaults(func=_cmd_export)

    _add_recording_commands(csub)


def _cmd_build(args: argparse.Namespace) -> int:
    corpus = corpus_of(args)
    items = None if args.split is None else _items(corpus, args.split, args.protocol)
    t0 = time.perf_counter()
    with backend_of(args, local_workers=None, preload=("navir_avsr.data.corpus", "navir_avsr.speech")) as backend:
        n = corpus.build(items, backend=backend)
    total = len(corpus.all_items() if items is None else items)
    print(json.dumps({"corpus": str(corpus.root), "synthesised": n, "clips": total,
                      "seconds": round(time.perf_counter() - t0, 2)}))
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    corpus = corpus_of(args)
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

    corpus = corpus_of(args)
    items = _items(corpus, args.split, args.protocol)
    if args.count > len(items):
        raise UserError(f"split {args.split!r} holds {len(items)} clips; cannot export {args.count}")
    if args.snr_db is not None:
        check_noise(args.noise, flag=None)  # before any work starts
    try:
        manifest = export_split(
            corpus, args.split, args.count, args.out, protocol=args.protocol,
            snr_db=args.snr_db, noise=args.noise, seed=args.seed, reverb=args.reverb, resume=args.resume,
        )
    except ValueError as exc:  # --resume into a folder of another export
        raise UserError(f"--resume: {exc}") from None
    print(json.dumps({"manifest": str(manifest), "clips": args.count,
                      "contact_sheet": str(args.out / "contact_sheet.png")}))
    return 0


# -- navir corpus import / record: users' own recordings ----------------------------------
def _grammar_arg(p: NavirParser) -> None:
    from navir_avsr.lang.grammar import GRAMMARS

    p.add_argument("--grammar", choices=tuple(GRAMMARS), default="navir",
                   help="the language transcripts must belong to (default navir)")


def _add_recording_commands(csub: SubCommands) -> None:
    """Register ``import`` and ``record`` on ``navir corpus``'s sub-parsers."""
    from navir_avsr.data.importer import VIDEO_KINDS

    imp = csub.add_parser("import", help="turn a folder of recordings (audio, optional video, transcripts) into a "
                                         "corpus that 'navir avsr train/eval/finetune --corpus' read")
    imp.add_argument("dir", type=Path, help="folder of utterances: <name>.wav (+ .mp4) + <name>.txt, one folder per "
                                            "speaker, or a manifest.jsonl / manifest.csv")
    imp.add_argument("--out", type=Path, required=True,
                     help="corpus folder to write (new, empty, or an earlier import)")
    imp.add_argument("--strict", action="store_true", help="stop at the first bad clip instead of skipping it")
    imp.add_argument("--video", choices=VIDEO_KINDS, default="auto",
                     help="videos show a whole face (lips are cropped), a lip crop, or auto: small frames are "
                          "lip crops (default auto)")
    imp.add_argument("--speaker", default=None, help="speaker of files directly in DIR (default: DIR's name)")
    imp.add_argument("--no-progress", action="store_true")
    _grammar_arg(imp)
    imp.set_defaults(func=_cmd_import)

    rec = csub.add_parser("record", help="guided recording session: webcam + microphone, one prompted sentence "
                                         "at a time, in the folder layout 'import' reads")
    rec.add_argument("--out", type=Path, required=True, help="session folder (OUT/<speaker>/...)")
    rec.add_argument("--speaker", required=True, help="who is speaking (names the sub-folder)")
    rec.add_argument("--count", type=positive_int, default=20, help="sentences to prompt (default 20)")
    rec.add_argument("--seed", type=int, default=0, help="which sentences, in which order (default 0)")
    rec.add_argument("--seconds", type=float, default=3.0, help="recording length per sentence (default 3)")
    rec.add_argument("--camera", default="0", help="camera index or device path (default 0)")
    rec.add_argument("--no-camera", action="store_true", help="record audio only")
    rec.add_argument("--device", default=None, help="microphone: sounddevice index or name (default: the system's)")
    rec.add_argument("--sample-rate", type=positive_int, default=SAMPLE_RATE,
                     help=f"microphone rate in Hz (default {SAMPLE_RATE})")
    _grammar_arg(rec)
    rec.set_defaults(func=_cmd_record)


def _cmd_import(args: argparse.Namespace) -> int:
    from navir_avsr.data.corpora import CorpusError
    from navir_avsr.data.importer import import_folder
    from navir_avsr.lang.grammar import grammar_named

    def skipped(name: str, reason: str) -> None:
        print(f"skipped {name}: {reason}", file=sys.stderr, flush=True)

    try:
        report = import_folder(args.dir, args.out, grammar=grammar_named(args.grammar), strict=args.strict,
                               video=args.video, speaker=args.speaker, progress=not args.no_progress,
                               on_reject=skipped)
    except CorpusError as exc:
        raise UserError(str(exc)) from exc
    out = report.to_dict()
    out.pop("rejected_clips")
    print(json.dumps({**out, "rejected_list": str(args.out / "rejected.jsonl")}))
    return 0


def _device(text: str | None) -> int | str | None:
    if text is None:
        return None
    return int(text) if text.strip().lstrip("-").isdigit() else text


def _cmd_record(args: argparse.Namespace) -> int:
    from navir_avsr.data.record import RecordingError, open_devices, prompts, record_session
    from navir_avsr.lang.grammar import grammar_named

    if not args.seconds > 0:
        raise UserError(f"--seconds must be positive, got {args.seconds}")
    sentences = prompts(grammar_named(args.grammar), args.count, args.seed)
    try:
        mic, cam = open_devices(camera=None if args.no_camera else _device(args.camera), device=_device(args.device),
                                sample_rate=args.sample_rate)
    except RecordingError as exc:
        raise UserError(str(exc)) from exc
    try:
        summary = record_session(args.out, sentences, speaker=args.speaker, microphone=mic, camera=cam,
                                 seconds=args.seconds)
    except RecordingError as exc:
        raise UserError(str(exc)) from exc
    except (KeyboardInterrupt, EOFError):
        print("\nstopped; run the same command again to go on", file=sys.stderr)
        return 130
    finally:
        mic.close()
        if cam is not None:
            cam.close()
    print(json.dumps({**summary, "next": f"navir corpus import {args.out} --out CORPUS"}))
    return 0
