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

from .args import SubCommands, UserError, log_line, positive_int
from .listening import (
    ListenFlags,
    add_listen_args,
    announced,
    check_listen_args,
    listen_settings,
    listening_line,
    open_listen_source,
)

__all__ = ["add_commands", "FLAGS"]

#: How ``navir listen`` spells the listening options (:mod:`.listening`).
FLAGS = ListenFlags("navir listen")


def add_commands(sub: SubCommands) -> None:
    """Register ``listen`` on the top-level ``navir`` parser."""
    from navir_avsr.model.shipped import BACKENDS

    p = sub.add_parser("listen", help="hear spoken commands from the microphone and webcam, or from a recording "
                                      "(--from), and print one JSON line per command")
    add_listen_args(p, FLAGS)
    p.add_argument("--model", default="av", help="shipped name (av, audio, video) or a .pt path (default av)")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads (default 1: one core)")
    p.add_argument("--backend", choices=BACKENDS, default="torch", help="the recognizer's backend (default torch)")
    p.set_defaults(func=_cmd_listen)


def _cmd_listen(args: argparse.Namespace) -> int:
    from navir_avsr.live import Heard, LiveError, listen
    from navir_avsr.model.nn.akida_engine import AkidaUnavailable
    from navir_avsr.model.recognizer import ModelFileError, Recognizer

    check_listen_args(args, FLAGS)
    try:
        rec = Recognizer.load(args.model, threads=args.threads, backend=args.backend)
    except (ModelFileError, AkidaUnavailable) as exc:
        raise UserError(str(exc)) from exc
    source = open_listen_source(args, FLAGS, needs_video=rec.needs_video)
    try:
        heard = listen(announced(source, listening_line(source, rec, args)), rec, listen_settings(args))
    except LiveError as exc:
        raise UserError(str(exc)) from exc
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
