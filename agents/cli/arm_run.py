"""``navir run``: carry spoken commands out on the simulated cell or a real xArm 6 (a dry run by default).

Each command (typed with ``--sentence``, decoded from a recorded clip with
``--from WAV [--video MP4]``, or heard live: ``--listen`` from the microphone and the
webcam, ``--listen-from FILE`` from a recording played as a live stream, as
``navir listen`` hears them, :mod:`.listening`) is planned in the simulated cell laid
out from the calibration, checked against its limits and, with ``--execute``, carried
out on the arm (:mod:`agents.arm`, docs/arm.md). stdout gets one JSON line per command
(what was heard, the outcome and why, the plan, the checks, what was executed) and,
when listening, one per event of the stream (``navir listen``'s event lines: no
speech, too short, no face, camera lost, ...); stderr the plans as text and the progress.

Exit codes: 0, every command was carried out (a dry run: planned and passed its
checks); 1, the run was stopped: the arm (an SDK error, a lost connection, Ctrl-C
while it moved or a plan was made) or the microphone (lost while listening), or the
arm could not be opened, with the reason on stderr; 2, bad input (nothing was done; a
real arm without ``--calibration``, or no microphone for ``--listen``, is bad input);
3, the run ended but some command was not carried out (not understood, unreliable and
not confirmed, refused). Ctrl-C while listening is how a live run ends: 0 or 3, as for
the commands heard until then.

Heavy imports happen inside the handler, so ``navir --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .args import SubCommands, UserError, check_camera, check_out_file, log_line, positive_int
from .listening import (
    ListenFlags,
    add_listen_args,
    check_listen_args,
    is_listening,
    listen_settings,
    listening_line,
    open_listen_source,
)

__all__ = ["add_commands", "ArmSpec", "parse_arm", "EXIT_ARM_STOPPED", "EXIT_NOT_ALL_DONE"]

EXIT_ARM_STOPPED = 1  # the run was stopped: the arm, or the microphone it listened to
EXIT_NOT_ALL_DONE = 3
_FAULTS = ("fail", "drop", "raise")
#: How ``navir run`` spells the listening options: its --from, --video and --camera are its own.
_LISTEN = ListenFlags("navir run", file="--listen-from", video="--listen-video", camera="--listen-camera",
                      live="--listen")


@dataclass(frozen=True)
class ArmSpec:
    """An ``--arm`` value: ``kind`` is ``sim``, ``xarm`` (``host``) or ``fake`` (with rehearsed ``faults``)."""

    kind: str
    host: str | None = None
    faults: dict[str, tuple[str, int]] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return {"sim": "sim", "xarm": f"xarm:{self.host}", "fake": "xarm:fake"}[self.kind]


def parse_arm(text: str) -> ArmSpec:
    """``sim``, ``xarm:HOST`` or ``xarm:fake[,fail=METHOD:N][,drop=METHOD:N][,raise=METHOD:N]``.

    Raises:
        UserError: anything else, a fault given twice, or one the fake cannot rehearse (a method it does not
            have: the message names those it has), which would never fire.
    """
    t = text.strip()
    if t == "sim":
        return ArmSpec("sim")
    if not t.startswith("xarm:") or not t[5:]:
        raise UserError(f"--arm: expected sim, xarm:HOST or xarm:fake, got {text!r}")
    host, *options = t[5:].split(",")
    if host != "fake":
        if options:
            raise UserError(f"--arm: only xarm:fake takes options ({','.join(options)})")
        return ArmSpec("xarm", host=host)
    from agents.arm.fake import FaultSpecError, check_fault

    faults: dict[str, tuple[str, int]] = {}
    for option in options:
        key, _, value = option.partition("=")
        method, _, n = value.partition(":")
        if key not in _FAULTS or not method or not n.isdigit() or int(n) < 1:
            raise UserError(f"--arm: xarm:fake options are {', '.join(k + '=METHOD:N' for k in _FAULTS)} (N from 1), "
                            f"got {option!r}")
        if key in faults:  # the fake stages one fault of each kind; the other would silently never fire
            raise UserError(f"--arm: xarm:fake takes {key}= once, got {key}={':'.join(map(str, faults[key]))} "
                            f"and {option}")
        try:
            check_fault(option, (method, int(n)))
        except FaultSpecError as exc:
            raise UserError(f"--arm: xarm:fake,{exc}") from None
        faults[key] = (method, int(n))
    return ArmSpec("fake", faults=faults)


def add_commands(sub: SubCommands) -> None:
    """Register ``run`` on the top-level ``navir`` parser."""
    r = sub.add_parser(
        "run", help="carry spoken commands out on the simulated cell or a real xArm 6 (dry run by default; JSON lines)",
        description="Plan each command in the simulated cell laid out from the calibration, check the plan against "
                    "the workspace box, the joint limits and the speed limits, print it, and with --execute carry it "
                    "out. The calibration, the checks and what a real cell needs: docs/arm.md.")
    r.add_argument("--arm", default="sim", metavar="ARM",
                   help="sim (NavirCell-v0), xarm:HOST (a uFactory xArm 6 at HOST; needs pip install 'navir[xarm]' "
                        "and --calibration), or xarm:fake (a stand-in arm that records every call and enforces the "
                        "limits; xarm:fake,fail=METHOD:N, drop=METHOD:N or raise=METHOD:N rehearses a fault at the "
                        "N-th call of METHOD) (default sim)")
    r.add_argument("--calibration", type=Path, default=None, metavar="FILE.json",
                   help="the cell calibration (JSON); sim and xarm:fake default to the simulated cell's "
                        "(as assets/calibration/sim_cell.json holds it), xarm:HOST needs one")
    mode = r.add_mutually_exclusive_group()
    mode.add_argument("--dry-run", action="store_true", help="print and check each plan; nothing moves (default)")
    mode.add_argument("--execute", action="store_true", help="carry each checked plan out on the arm")
    r.add_argument("--sentence", action="append", default=[], metavar="S",
                   help="a command as typed, in the grammar (repeat for several, carried out in order)")
    r.add_argument("--from", dest="wav", action="append", type=Path, default=[], metavar="WAV",
                   help="a recorded spoken command (repeat for several, in order)")
    r.add_argument("--video", action="append", type=Path, default=[], metavar="MP4",
                   help="the lip video of each --from, in the same order (alone: clips for a video model)")
    r.add_argument("--model", default=None,
                   help="recognizer: shipped name or .pt path (default av with --video, else audio; video for "
                        "--video alone; listening: av, or audio for a recording without a picture)")
    r.add_argument("--threads", type=positive_int, default=1, help="torch threads of the recognizer (default 1)")
    r.add_argument("--seed", type=int, default=0, help="seed of the planning episodes: the simulated start pose")
    g = r.add_argument_group("--arm sim")
    g.add_argument("--out", type=Path, default=None, metavar="FILE.mp4",
                   help="with --execute: record each episode to this MP4 ({episode} in the name keeps one per "
                        "command; otherwise each replaces the last)")
    g.add_argument("--window", action="store_true", help="with --execute: show the episodes in MuJoCo's viewer")
    g.add_argument("--camera", default="front", help="front, overhead or wrist (default front)")
    g.add_argument("--width", type=positive_int, default=480)
    g.add_argument("--height", type=positive_int, default=480)
    add_listen_args(r.add_argument_group("listening live (as navir listen hears; docs/listen.md)"), _LISTEN)
    x = r.add_argument_group("--arm xarm:*")
    x.add_argument("--log", type=Path, default=None, metavar="FILE.jsonl",
                   help="append every SDK call (method, arguments, return code) to this JSON-lines file")
    r.add_argument("--write-calibration", type=Path, default=None, metavar="PATH",
                   help="write the calibration template (the simulated cell's, to measure a real cell into) to PATH "
                        "and exit; an existing file is never overwritten")
    r.set_defaults(func=_cmd_run)


# -- checks (all before any work) ------------------------------------------------------------------
def _check_options(args: argparse.Namespace, arm: ArmSpec) -> None:
    listening = is_listening(args)
    if not args.sentence and not args.wav and not args.video and not listening:
        raise UserError("give the commands: --sentence S, --from WAV [--video MP4], --listen (the microphone and the "
                        "webcam) or --listen-from FILE (docs/arm.md)")
    if args.sentence and (args.wav or args.video):
        raise UserError("give either --sentence or --from/--video, not both")
    if listening and (args.sentence or args.wav or args.video):
        raise UserError("--listen and --listen-from hear the commands live; give no --sentence, --from or --video "
                        "with them")
    check_listen_args(args, _LISTEN, listening=listening)
    if args.wav and args.video and len(args.wav) != len(args.video):
        raise UserError(f"--video: give one per --from ({len(args.wav)} --from, {len(args.video)} --video)")
    for p in [*args.wav, *args.video]:
        if not p.is_file():
            raise UserError(f"{p}: no such file")
    if arm.kind != "sim":
        for flag, given in (("--out", args.out is not None), ("--window", args.window)):
            if given:
                raise UserError(f"{flag} is for --arm sim")
    elif args.log is not None:
        raise UserError("--log records the SDK calls of --arm xarm:HOST or xarm:fake")
    if (args.out is not None or args.window) and not args.execute:
        raise UserError("--out and --window show the episodes --execute plays; add --execute")
    check_out_file(args.out, "--out", ".mp4")
    check_out_file(args.log, "--log")
    check_camera(args.camera)
    if args.out is not None and (args.width % 2 or args.height % 2 or min(args.width, args.height) < 64):
        raise UserError(f"--width/--height: the video needs even sizes of at least 64, got {args.width}x{args.height}")


def _calibration(args: argparse.Namespace, arm: ArmSpec):
    from agents.arm.calibration import CalibrationError, cell_calibration, load_calibration

    if args.calibration is None:
        if arm.kind == "xarm":
            raise UserError(f"--arm {arm.label} needs --calibration: nothing is planned for a real cell without its "
                            f"calibration. Write a template with 'navir run --write-calibration cell.json' and "
                            f"measure the cell into it (docs/arm.md)")
        return cell_calibration()
    try:
        return load_calibration(args.calibration)
    except CalibrationError as exc:
        raise UserError(str(exc)) from None


def _load(name: str, threads: int):
    from agents.factory import load_recognizer
    from navir_avsr.model.recognizer import ModelFileError

    try:
        return load_recognizer(name, threads=threads)
    except ModelFileError as exc:
        raise UserError(f"--model: {exc}") from None


def _recognizer(args: argparse.Namespace):
    rec = _load(args.model or ("av" if args.wav and args.video else "audio" if args.wav else "video"), args.threads)
    if rec.needs_audio and not args.wav:
        raise UserError(f"model {rec.name!r} ({rec.modality}) needs the audio: give --from WAV")
    if rec.needs_video and not args.video:
        raise UserError(f"model {rec.name!r} ({rec.modality}) needs the lips: give --video MP4 (one per --from)")
    return rec


def _heard(args: argparse.Namespace):
    from agents.arm.heard import from_files, from_sentences

    if is_listening(args):
        return _live(args)
    if args.sentence:
        return from_sentences(args.sentence)
    rec = _recognizer(args)
    n = max(len(args.wav), len(args.video))
    clips = [(args.wav[i] if args.wav else None, args.video[i] if args.video else None) for i in range(n)]
    return from_files(clips, rec)


def _live(args: argparse.Namespace) -> _Live:
    """The live stream and the recognizer, opened now, so that a missing device or a bad model fails before any
    planning; nothing is captured until the run iterates it."""
    from navir_avsr.live import LiveError, listen

    source = None
    if args.listen_file is not None:  # a recording: its picture decides the default model
        source = open_listen_source(args, _LISTEN, needs_video=False)
    try:
        rec = _load(args.model or ("audio" if source is not None and not source.has_video else "av"), args.threads)
        if source is None:
            source = open_listen_source(args, _LISTEN, needs_video=rec.needs_video)
    except BaseException:
        if source is not None:
            source.close()
        raise
    try:
        items = listen(source, rec, listen_settings(args))  # closes the source if it raises
    except LiveError as exc:
        raise UserError(str(exc)) from exc
    return _Live(items, listening_line(source, rec, args))


class _Live:
    """The commands heard live, for :func:`agents.arm.session.run_session` (:func:`agents.arm.heard.from_live`).

    Each notice of the stream is printed as an event line (stdout) and said on stderr, and the loop goes
    on. The stream ends at its end, at ``--seconds``, when the microphone is lost, when it breaks
    (``failure``), or at Ctrl-C while it is being listened to (``interrupted``): then no plan is being made
    and nothing is being sent, so the run ends as if the stream had.
    """

    def __init__(self, items: Any, line: str) -> None:
        self.items, self.line = items, line  # what navir_avsr.live.listen yields; closing it closes the source
        self.microphone_lost = False
        self.interrupted = False
        self.failure = ""

    def _notice(self, notice: Any) -> None:
        print(json.dumps(notice.to_dict()), flush=True)
        log_line(f"{notice.event}: {notice.detail}" if notice.detail else notice.event)
        self.microphone_lost = self.microphone_lost or notice.event == "microphone lost"

    def __iter__(self):
        from agents.arm.heard import from_live
        from navir_avsr.live import LiveError

        log_line(self.line)
        try:
            yield from from_live(self.items, on_notice=self._notice)
        except KeyboardInterrupt:
            self.interrupted = True
            log_line("stopped listening (Ctrl-C); nothing was being planned or sent")
        except LiveError as exc:
            self.failure = str(exc)
        finally:
            self.items.close()

    def close(self) -> None:
        self.items.close()


def _confirm(heard, *, keys_on_stdin: bool = False) -> bool:
    """Ask the operator about an unreliable decode, on an interactive terminal only.

    ``keys_on_stdin``: the terminal's Enter is the push-to-talk key, read by another thread, which would take
    the answer for a press; nothing is asked then, and nothing unreliable is carried out.
    """
    if keys_on_stdin:
        log_line(f"  not confirmed: with --push-to-talk the terminal's Enter is the talk key, so '{heard.sentence}' "
                 f"is not carried out; say it again")
        return False
    if not sys.stdin.isatty():
        log_line(f"  not confirmed: stdin is not a terminal, so '{heard.sentence}' is not carried out")
        return False
    print(f'navir: heard "{heard.sentence}", but {heard.note}. Carry it out? [y/N] ', end="", file=sys.stderr,
          flush=True)
    try:
        answer = input()
    except EOFError:
        return False
    return answer.strip().lower() in ("y", "yes")


# -- navir run ------------------------------------------------------------------------------------
def _cmd_run(args: argparse.Namespace) -> int:
    if args.write_calibration is not None:
        return _write_template(args.write_calibration)
    arm = parse_arm(args.arm)
    _check_options(args, arm)
    cal = _calibration(args, arm)
    heard = _heard(args)  # loads the recognizer and opens a live stream now: they fail before any planning
    live = heard if isinstance(heard, _Live) else None
    push_to_talk = live is not None and args.listen_mode == "push-to-talk"

    from agents.arm.plan import Planner
    from agents.arm.session import run_session
    from agents.arm.xarm import ArmFault
    from navir_avsr.runtime.atomic import JsonlAppender

    for out in (args.out, args.log):
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
    log_file = JsonlAppender(args.log) if args.log is not None else None
    fake = None
    target: Any = None
    try:
        with Planner(cal, seed=args.seed) as planner:
            if args.execute:
                target, fake = _open_arm(args, arm, cal, log_file)

            def emit(record: dict[str, Any]) -> None:
                record["arm"] = arm.label if args.execute else f"{arm.label} (dry run)"
                if fake is not None:
                    record["fake_arm"] = {"calls": len(fake.calls), "motions": len(fake.motions()),
                                          "violations": list(fake.violations)}
                print(json.dumps(record), flush=True)

            summary = run_session(heard, planner, target, confirm=lambda h: _confirm(h, keys_on_stdin=push_to_talk),
                                  emit=emit, log=log_line)
    except ArmFault as exc:
        print(f"navir: the arm {'was stopped' if exc.stopped else 'was not used'}: {exc.reason}", file=sys.stderr)
        return EXIT_ARM_STOPPED
    except KeyboardInterrupt:  # while a plan was made (a motion in progress is the driver's: an ArmFault)
        print("navir: interrupted (Ctrl-C) between motions: nothing was moving, and nothing more is sent",
              file=sys.stderr)
        return EXIT_ARM_STOPPED
    finally:
        if live is not None:
            live.close()
        if target is not None and hasattr(target, "close"):
            target.close()
        if log_file is not None:
            log_file.close()
    log_line(f"navir run: {summary.total} command(s): "
             + ", ".join(f"{n} {k}" for k, n in sorted(summary.counts.items())))
    if live is not None and live.failure:
        if not summary.total:  # nothing was heard: the stream was bad input
            raise UserError(live.failure)
        print(f"navir: listening stopped: {live.failure}", file=sys.stderr)
        return EXIT_ARM_STOPPED
    if live is not None and live.microphone_lost:
        print("navir: the run was stopped: the microphone was lost", file=sys.stderr)
        return EXIT_ARM_STOPPED
    return 0 if summary.all_done else EXIT_NOT_ALL_DONE


def _open_arm(args: argparse.Namespace, arm: ArmSpec, cal, log_file):
    """The arm ``--execute`` drives, and the fake behind it (or None)."""
    if arm.kind == "sim":
        from agents.arm.simarm import SimArm

        try:
            return SimArm(cal, out=args.out, window=args.window, camera=args.camera, width=args.width,
                          height=args.height), None
        except ValueError as exc:  # render_mode human without a display
            raise UserError(f"--window: {exc}") from None
    from agents.arm.fake import FakeXArm
    from agents.arm.xarm import XArmDriver

    log = log_file.append if log_file is not None else None
    if arm.kind == "xarm":
        return XArmDriver.open(arm.host, cal, log=log), None
    fake = FakeXArm("fake", calibration=cal, fail_on=arm.faults.get("fail"), drop_on=arm.faults.get("drop"),
                    raise_on=arm.faults.get("raise"))
    driver = XArmDriver(fake, cal, log=log)
    driver.prepare()
    return driver, fake


def _write_template(path: Path) -> int:
    from agents.arm.calibration import write_calibration

    if path.exists():
        raise UserError(f"--write-calibration: {path} exists; it is never overwritten (move it away, or choose "
                        f"another name)")
    check_out_file(path, "--write-calibration")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_calibration(path)
    log_line(f"wrote the calibration template (the simulated cell's) to {path}; measure the real cell into it: "
             f"docs/arm.md")
    return 0
