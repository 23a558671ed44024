"""What the commands that listen share: the listening options, their checks, the stream they open.

``navir listen`` and ``navir run --listen`` hear commands the same way: the same options (the
voice-activity detector or push-to-talk, the microphone, the camera, the lip crop, a recording
played as live) reach :func:`navir_avsr.live.open_source` and
:class:`navir_avsr.live.ListenSettings` through the helpers here. The two commands spell a few
options differently (``navir run`` has a ``--from``, a ``--video`` and a ``--camera`` of its own),
so each passes its :class:`ListenFlags`; the values always land in the same ``args`` names:
``listen_file``, ``listen_video``, ``listen_mode``, ``webcam``, ``device``, ``crop``,
``cross_check``, ``realtime``, ``seconds`` (and ``listen_live`` for a command that has a flag for
the devices). An option left out is None (False for the switches), so a command can tell what was given.

Heavy imports happen inside the helpers, so building the parser stays fast.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .args import UserError, log_line

__all__ = ["ListenFlags", "add_listen_args", "is_listening", "check_listen_args", "open_listen_source",
           "listen_settings", "listening_line", "announced"]


@dataclass(frozen=True)
class ListenFlags:
    """How one command spells its listening options.

    Attributes:
        command: the command, for messages (``navir listen``).
        file, video: the recording played as live, and the video beside it.
        camera: the webcam.
        live: the switch that selects the microphone and the camera; None when they are the default.
    """

    command: str
    file: str = "--from"
    video: str = "--video"
    camera: str = "--camera"
    live: str | None = None


def add_listen_args(p: Any, flags: ListenFlags) -> None:
    """Add the listening options (module docstring) to ``p``, a parser or an argument group."""
    from navir_avsr.live import CROP_MODES
    from navir_avsr.live.vad import VAD_KINDS

    devices = "the microphone and the webcam"
    source = p.add_mutually_exclusive_group() if flags.live else p
    if flags.live:
        source.add_argument(flags.live, dest="listen_live", action="store_true",
                            help=f"hear the commands from {devices} as they are spoken (Ctrl-C stops)")
    source.add_argument(flags.file, dest="listen_file", type=Path, default=None, metavar="FILE",
                        help=f"play this recording as if it were live: a WAV (with {flags.video} for the lips) or a "
                             f"video with a sound track" + ("" if flags.live else f" (default: {devices})"))
    p.add_argument(flags.video, dest="listen_video", type=Path, default=None, metavar="MP4",
                   help=f"with {flags.file} WAV: the video of the face or the lips beside it")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--vad", dest="listen_mode", action="store_const", const="vad", default=None,
                     help="find each command by voice-activity detection (default)")
    how.add_argument("--push-to-talk", dest="listen_mode", action="store_const", const="push-to-talk",
                     help="the operator presses Enter to start a command and Enter again to end it (for loud "
                          "machinery, where the voice-activity detector hears the noise as speech)")
    p.add_argument("--detector", choices=VAD_KINDS, default=None,
                   help="with voice-activity detection: silero (a trained detector that hears speech through "
                        "machinery noise) or energy (level above the noise floor) (default silero)")
    p.add_argument("--lip-gate", action="store_true",
                   help="with a model that reads lips: a frame is speech only while the mouth moves (keeps "
                        "other talkers out; can cut into a command whose mouth it misses)")
    p.add_argument("--cross-check", action="store_true",
                   help="trust a command only if two cuts of it (with 0.03 s and 0.2 s of the silence after it) "
                        "decode to the same sure sentence: fewer sure commands, 0.35 s to each answer, but speech "
                        "outside the commands is less often taken for one")
    p.add_argument("--realtime", action="store_true",
                   help=f"with {flags.file}: play at the recording's own pace (default: as fast as it is heard)")
    p.add_argument("--device", default=None, help="microphone: sounddevice index or name (default: the system's)")
    p.add_argument(flags.camera, dest="webcam", default=None, metavar="CAMERA",
                   help="webcam: index or device path (default 0)")
    p.add_argument("--crop", choices=CROP_MODES, default=None,
                   help="video shows a face (the lips are cropped), a lip crop, or auto: small frames are lip "
                        "crops (default auto)")
    p.add_argument("--seconds", type=float, default=None, metavar="S",
                   help=f"stop after S seconds of audio (default: at Ctrl-C, or at the end of {flags.file})")


def is_listening(args: argparse.Namespace) -> bool:
    """Whether the options ask for a live stream: the devices' switch, or a recording to play as live."""
    return bool(getattr(args, "listen_live", False)) or args.listen_file is not None


def _given(args: argparse.Namespace, flags: ListenFlags) -> list[str]:
    values = {flags.video: args.listen_video is not None, f"--{args.listen_mode}": args.listen_mode is not None,
              "--cross-check": args.cross_check, "--realtime": args.realtime, "--device": args.device is not None,
              flags.camera: args.webcam is not None, "--crop": args.crop is not None,
              "--seconds": args.seconds is not None, "--detector": args.detector is not None,
              "--lip-gate": args.lip_gate}
    return [flag for flag, given in values.items() if given]


def check_listen_args(args: argparse.Namespace, flags: ListenFlags, *, listening: bool = True) -> None:
    """Refuse listening options that do not go together, before anything is loaded or opened.

    ``listening``: whether the command listens this time; when it does not (``navir run --sentence``),
    any listening option given would do nothing, and is refused.

    Raises:
        UserError: naming the options.
    """
    if not listening:
        given = _given(args, flags)
        if given:
            raise UserError(f"{', '.join(given)}: listening options; they go with {flags.live} or {flags.file} FILE")
        return
    if args.listen_file is None and (args.listen_video is not None or args.realtime):
        raise UserError(f"{flags.video} and --realtime go with {flags.file} FILE")
    if args.seconds is not None and not args.seconds > 0:
        raise UserError(f"--seconds must be positive, got {args.seconds}")
    if args.listen_mode == "push-to-talk" and (args.detector is not None or args.lip_gate):
        raise UserError("--detector and --lip-gate choose how voice-activity detection finds a command; "
                        "with --push-to-talk the key does")


def open_listen_source(args: argparse.Namespace, flags: ListenFlags, *, needs_video: bool) -> Any:
    """The stream the options name (:func:`navir_avsr.live.open_source`): the recording of ``flags.file`` played
    as live, or the microphone and, with ``needs_video``, the camera. Push-to-talk reads Enter from stdin.

    Raises:
        UserError: what cannot be opened, with what to do instead (another device, what to install, a recording).
    """
    from navir_avsr.live import SourceError, open_source

    keys = sys.stdin if args.listen_mode == "push-to-talk" else None
    camera = (0 if args.webcam is None else args.webcam) if needs_video else None
    try:
        return open_source(args.listen_file, args.listen_video, realtime=args.realtime, keys=keys,
                           device=args.device, camera=camera)
    except SourceError as exc:
        msg = str(exc)
        if exc.missing is None:
            raise UserError(msg) from exc
        if exc.missing == "camera":
            msg += f"; give {flags.camera} N for another camera, or an audio-only model (--model audio)"
        elif exc.missing == "microphone":
            msg += "; give --device N for another microphone"
        raise UserError(f"{msg}. Without a microphone and a camera, replay a recording: {flags.command} {flags.file} "
                        f"FILE.wav {flags.video} FILE.mp4") from exc


def listen_settings(args: argparse.Namespace) -> Any:
    """The :class:`navir_avsr.live.ListenSettings` of the options (a left-out option takes the loop's default)."""
    from navir_avsr.live import ListenSettings

    return ListenSettings(mode=args.listen_mode or "vad", lips_gate=args.lip_gate, crop=args.crop or "auto",
                          max_seconds=args.seconds, cross_check=args.cross_check,
                          **({"vad": args.detector} if args.detector else {}))


def listening_line(source: Any, recognizer: Any, args: argparse.Namespace) -> str:
    """What the operator is told as listening starts: what is heard, by which model, and how to speak."""
    how = ("press Enter to start a command, Enter again to end it" if args.listen_mode == "push-to-talk"
           else "speak a command; Ctrl-C stops")
    return f"listening to {source.name} with the {recognizer.name!r} model ({recognizer.modality}): {how}"


def announced(source: Any, line: str) -> Any:
    """``source``, which says ``line`` (:func:`listening_line`) on stderr once its first item has arrived.

    Opening a stream checks only what can be checked without reading it; a recording whose sound cannot be
    decoded, or a device that fails at its first block, fails at the first item. Saying "speak a command"
    after that item means such a failure is the only thing the operator sees. Every other attribute is the
    source's own.
    """
    return _Announced(source, line)


class _Announced:
    def __init__(self, source: Any, line: str) -> None:
        self._source, self._line = source, line

    def __getattr__(self, name: str) -> Any:
        return getattr(self._source, name)

    def __iter__(self):
        items = iter(self._source)
        first = next(items, None)  # raises what reading the stream raises, before anything is said
        log_line(self._line)
        if first is not None:
            yield first
            yield from items
