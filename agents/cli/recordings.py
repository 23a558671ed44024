"""``navir corpus import`` and ``navir corpus record``: users' own recordings as a corpus.

Heavy imports (OpenCV, PyAV, sounddevice) happen inside the handlers.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .corpus import UserError, _positive_int
from navir_avsr.media.spec import SAMPLE_RATE

__all__ = ["add_commands"]


def _grammar_arg(p: argparse.ArgumentParser) -> None:
    from navir_avsr.lang.grammar import GRAMMARS

    p.add_argument("--grammar", choices=tuple(GRAMMARS), default="navir",
                   help="the language transcripts must belong to (default navir)")


def add_commands(csub: argparse._SubParsersAction) -> None:
    """Register ``import`` and ``record`` on ``navir corpus``'s sub-parsers."""
    from navir_avsr.data.importer import VIDEO_KINDS

    imp = csub.add_parser("import", help="turn a folder of recordings (audio, optional video, transcripts) into a "
                                         "corpus that 'navir avsr train/eval/finetune --corpus' read")
    imp.add_argument("dir", type=Path, help="folder of utterances: <name>.wav (+ .mp4) + <name>.txt, one folder per "
                                            "speaker, or a manifest.jsonl / manifest.csv")
    imp.add_argument("--out", type=Path, required=True, help="corpus folder to write (new, empty, or an earlier import)")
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
    rec.add_argument("--count", type=_positive_int, default=20, help="sentences to prompt (default 20)")
    rec.add_argument("--seed", type=int, default=0, help="which sentences, in which order (default 0)")
    rec.add_argument("--seconds", type=float, default=3.0, help="recording length per sentence (default 3)")
    rec.add_argument("--camera", default="0", help="camera index or device path (default 0)")
    rec.add_argument("--no-camera", action="store_true", help="record audio only")
    rec.add_argument("--device", default=None, help="microphone: sounddevice index or name (default: the system's)")
    rec.add_argument("--sample-rate", type=_positive_int, default=SAMPLE_RATE, help=f"microphone rate in Hz (default {SAMPLE_RATE})")
    _grammar_arg(rec)
    rec.set_defaults(func=_cmd_record)


def _cmd_import(args: argparse.Namespace) -> int:
    from navir_avsr.data.corpora import CorpusError
    from navir_avsr.lang.grammar import grammar_named
    from navir_avsr.data.importer import import_folder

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
    from navir_avsr.lang.grammar import grammar_named
    from navir_avsr.data.record import RecordingError, open_devices, prompts, record_session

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
