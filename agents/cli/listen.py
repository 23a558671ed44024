"""``navir listen``: hear spoken commands live (microphone + webcam) or from a recording, one JSON line each.

stdout carries one JSON object per line, as it happens: a command (``sentence``, ``command``,
``score``, ``reliable``, ``confirm``, ``why``, ``latency_ms``, ``t_start``, ``t_end``, ``lips``) or an
event (``event``, ``t``, ``detail``: no speech, too short, too long, not decoded, no face, camera
lost, ...; :data:`navir_avsr.live.NOTICES`). stderr speaks to the operator: what is listening,
and every command that must be confirmed before anything acts on it.

Heavy imports (torch, the model, OpenCV, PortAudio) happen inside the handler so that
``navir --help`` stays fast. Bad input raises :class:`agents.cli.args.UserError`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .args import SubCommands, UserError, log_line, positive_int

__all__ = ["add_commands"]


def add_commands(sub: SubCommands) -> None:
    """Register ``listen`` on the top-level ``navir`` parser."""
    from navir_avsr.live import CROP_MODES
    from navir_avsr.model.shipped import BACKENDS

    p = sub.add_parser("listen", help="hear spoken commands from the microphone and webcam, or from a recording "
                                      "(--from), and print one JSON line per command")
    p.add_argument("--from", dest="source", type=Path, default=None, metavar="FILE",
                   help="play this recording as if it were live: a WAV (with --video for the lips) or a video with "
                        "a sound track (default: the microphone and the camera)")
    p.add_argument("--video", type=Path, default=None, metavar="MP4",
                   help="with --from WAV: the video of the face or the lips beside it")
    p.add_argument("--model", default="av", help="shipped name (av, audio, video) or a .pt path (default av)")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--vad", dest="mode", action="store_const", const="vad",
                     help="find each command by voice-activity detection (default)")
    how.add_argument("--push-to-talk", dest="mode", action="store_const", const="push-to-talk",
                     help="the operator presses Enter to start a command and Enter again to end it (for loud "
                          "machinery, where the voice-activity detector hears the noise as speech)")
    p.set_defaults(mode="vad")
    p.add_argument("--cross-check", action="store_true",
                   help="trust a command only if two cuts of it (with 0.03 s and 0.2 s of the silence after it) "
                        "decode to the same sure sentence: fewer sure commands, 0.35 s to each answer, but speech "
                        "outside the commands is less often taken for one")
    p.add_argument("--realtime", action="store_true",
                   help="with --from: play at the recording's own pace (default: as fast as it is heard)")
    p.add_argument("--device", default=None, help="microphone: sounddevice index or name (default: the system's)")
    p.add_argument("--camera", default="0", help="camera index or device path (default 0)")
    p.add_argument("--crop", choices=CROP_MODES, default="auto",
                   help="video shows a face (the lips are cropped), a lip crop, or auto: small frames are lip "
                        "crops (default auto)")
    p.add_argument("--seconds", type=float, default=None, metavar="S",
                   help="stop after S seconds of audio (default: at Ctrl-C, or at the end of --from)")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads (default 1: one core)")
    p.add_argument("--backend", choices=BACKENDS, default="torch", help="the recognizer's backend (default torch)")
    p.set_defaults(func=_cmd_listen)


def _device(text: str | None) -> int | str | None:
    if text is None:
        return None
    return int(text) if text.strip().lstrip("-").isdigit() else text


def _open_source(args: argparse.Namespace, needs_video: bool):
    from navir_avsr.data.record import RecordingError
    from navir_avsr.live import DeviceSource, FileSource, LiveError

    keys = sys.stdin if args.mode == "push-to-talk" else None
    if args.source is not None:
        if args.mode == "push-to-talk" and not args.realtime:
            raise UserError("--push-to-talk with --from needs --realtime (nobody can press a key as fast as the "
                            "file plays otherwise)")
        try:
            return FileSource(args.source, args.video, realtime=args.realtime, keys=keys)
        except LiveError as exc:
            raise UserError(str(exc)) from exc
    if args.video is not None or args.realtime:
        raise UserError("--video and --realtime go with --from FILE")
    try:
        return DeviceSource(device=_device(args.device), camera=_device(args.camera) if needs_video else None,
                            keys=keys)
    except RecordingError as exc:
        msg = str(exc)
        if msg.startswith("no camera"):
            msg += "; give --camera N for another camera, or an audio-only model (--model audio)"
        elif "install" not in msg:  # a device PortAudio does not have (not a missing library)
            msg += "; give --device N for another microphone"
        raise UserError(f"{msg}. Without a microphone and a camera, replay a recording: navir listen --from FILE.wav "
                        f"--video FILE.mp4") from exc


def _cmd_listen(args: argparse.Namespace) -> int:
    from navir_avsr.live import Heard, ListenSettings, LiveError, listen
    from navir_avsr.model.nn.akida_engine import AkidaUnavailable
    from navir_avsr.model.recognizer import ModelFileError, Recognizer

    try:
        rec = Recognizer.load(args.model, threads=args.threads, backend=args.backend)
    except (ModelFileError, AkidaUnavailable) as exc:
        raise UserError(str(exc)) from exc
    if args.seconds is not None and not args.seconds > 0:
        raise UserError(f"--seconds must be positive, got {args.seconds}")
    source = _open_source(args, rec.needs_video)
    try:
        heard = listen(source, rec, ListenSettings(mode=args.mode, crop=args.crop, max_seconds=args.seconds,
                                                   cross_check=args.cross_check))
    except LiveError as exc:
        raise UserError(str(exc)) from exc
    how = ("press Enter to start a command, Enter again to end it" if args.mode == "push-to-talk"
           else "speak a command; Ctrl-C stops")
    log_line(f"listening to {source.name} with the {rec.name!r} model ({rec.modality}): {how}")
    commands = unsure = 0
    code = 0
    try:
        for out in heard:
            print(json.dumps(out.to_dict()), flush=True)
            if isinstance(out, Heard):
                commands += 1
                if out.confirm:
                    unsure += 1
                    log_line(f"UNSURE, not to be executed without confirmation: {out.sentence!r} "
                             f"({'; '.join(out.why)})")
            else:
                log_line(f"{out.event}: {out.detail}" if out.detail else out.event)
                if out.event == "microphone lost":
                    code = 1  # stopped safely, but not as asked
    except KeyboardInterrupt:
        log_line("stopped")
    except LiveError as exc:
        raise UserError(str(exc)) from exc
    finally:
        heard.close()
    log_line(f"{commands} command{'' if commands == 1 else 's'} heard, {unsure} of them unsure")
    return code
