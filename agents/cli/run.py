"""``navir eval`` and ``navir render``: closed-loop evaluation, SNR sweeps and episode videos.

Heavy imports (gymnasium, mujoco, torch, PyAV) happen inside the handlers so
that ``navir --help`` stays fast. Every check of the user's input (names,
counts, noise, model files, output paths, the GL backend) runs before the
first episode; a bad input raises :class:`agents.cli.args.UserError`, which
the ``navir`` command prints without a traceback and exits 2 on.

Negative SNR lists work as written (``--snr-db -20,-15,-10``, as
``--snr-db=-20,-15,-10``): ``--snr-db`` is a number option of
:class:`agents.cli.args.NavirParser`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .args import (
    SubCommands,
    UserError,
    add_backend_args,
    add_condition_args,
    add_speakers_arg,
    backend_of,
    check_camera,
    check_noise,
    check_out_file,
    check_verbs,
    fraction,
    log_line,
    names,
    noise_help,
    positive_int,
    snr_value,
    snr_values,
)

__all__ = ["add_commands"]


def add_commands(sub: SubCommands) -> None:
    """Register ``eval`` and ``render`` on the top-level ``navir`` parser."""
    e = sub.add_parser(
        "eval", help="closed-loop evaluation: spoken command -> decoded command -> robot -> success (JSON)",
        description="Run seeded NavirCell episodes with a policy that hears the command through one modality and "
                    "print the summary. --sweep runs every SNR x modality cell into a results folder "
                    "(results.jsonl, sweep.md, success_vs_snr.png, versions.json).")
    e.add_argument("--policy", default="scripted",
                   help="scripted, reactive (the scripted plans as a feedback law, the teacher of --algo bc), or "
                        "sb3:NAME_OR_PATH for a saved stable-baselines3 policy zip (a shipped name under "
                        "agents/policies/ or a path) (default scripted)")
    e.add_argument("--modality", default="av",
                   help="av, audio, video (the shipped recognizer) or oracle (the true command, a reference) "
                        "(default av)")
    e.add_argument("--snr-db", default=None, numbers=True,
                   help="noise SNR in dB, or 'clean'; with --sweep a comma list (default -10; sweep default "
                        "-20,-15,-10,-5,0,5,10)")
    e.add_argument("--noise", default="machinery", help=noise_help())
    add_condition_args(e, video_degrade=True)
    add_speakers_arg(e, default="unseen")
    e.add_argument("--verbs", default=None,
                   help="comma list of verbs to cover (default all: move,pick,place,goto,rotate)")
    e.add_argument("--episodes", type=positive_int, default=50, help="episodes (per cell with --sweep; default 50)")
    e.add_argument("--workers", type=positive_int, default=None,
                   help="worker processes (default 1), or with --backend ray actors (default: the cluster's CPUs)")
    e.add_argument("--seed", type=int, default=0, help="episode i uses seed + i (default 0)")
    e.add_argument("--out", type=Path, default=None, help="write every episode record to this JSON-lines file")
    e.add_argument("--video", nargs="?", const="", default=None, metavar="FILE.mp4",
                   help="also record one episode of the run (the first failure, else the first episode) to an MP4 "
                        "with sound (default name: episode.mp4, in --out-dir with --sweep)")
    e.add_argument("--resume", action="store_true",
                   help="with --out: keep the episodes already in FILE (complete lines) and run the rest; with "
                        "--sweep: reuse finished cells of OUT_DIR/results.jsonl. Refused when the file was written "
                        "with other settings")
    e.add_argument("--max-crash-rate", type=fraction, default=0.0, metavar="RATE",
                   help="exit 1 when more than this share of the episodes crashed (raised or killed their worker; "
                        "with --sweep: over all cells); the summary is printed first (default 0: any crash)")
    e.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_backend_args(e)
    s = e.add_argument_group("sweep")
    s.add_argument("--sweep", action="store_true", help="sweep SNRs (--snr-db list) x modalities (--modalities)")
    s.add_argument("--modalities", default=None, help="comma list for --sweep (default audio,video,av)")
    s.add_argument("--out-dir", type=Path, default=None, help="results folder for --sweep (default results/)")
    e.set_defaults(func=_cmd_eval)

    r = sub.add_parser(
        "render", help="record one episode to MP4: noisy command as sound, lip clip inset, captions, outcome",
        description="Record one seeded episode offscreen: the scene is held while the noisy command plays (its lip "
                    "clip in a picture-in-picture), then the robot acts in real time, then the outcome is held.")
    r.add_argument("--out", type=Path, required=True, help="the .mp4 to write")
    r.add_argument("--seed", type=int, default=0,
                   help="episode seed; the command is the one episode SEED of 'navir eval --seed 0' speaks (default 0)")
    r.add_argument("--sentence", default=None, help="speak this sentence instead (must be in the grammar)")
    r.add_argument("--snr-db", default="-10", numbers=True, help="noise SNR in dB, or 'clean' (default -10)")
    r.add_argument("--noise", default="machinery", help=noise_help())
    add_condition_args(r, video_degrade=True)
    add_speakers_arg(r, default="unseen")
    r.add_argument("--camera", default="front", help="front, overhead or wrist (default front)")
    r.add_argument("--modality", default="av", help="av, audio, video or oracle (default av)")
    r.add_argument("--policy", default="scripted", help="scripted, reactive or sb3:NAME_OR_PATH (default scripted)")
    r.add_argument("--width", type=positive_int, default=480)
    r.add_argument("--height", type=positive_int, default=480)
    r.add_argument("--fps", type=float, default=None, help="video frame rate (default: the env's control rate, 20)")
    r.set_defaults(func=_cmd_render)


#: What a Ray actor imports as it starts, before its first episode (:func:`agents.evaluate.run_episode`).
_EPISODE_MODULES = ("agents.evaluate",)


# -- shared checks (all before any work) ----------------------------------------------
def _check_policy(ev, name: str) -> None:
    if name.startswith(ev.SB3_PREFIX):
        try:  # resolves the zip and loads it once (torch, SB3), so a bad file fails before any episode
            ev.resolve_policy(name)
        except ValueError as exc:
            raise UserError(f"--policy: {exc}") from None
        return
    if name not in ev.POLICIES:
        raise UserError(f"unknown policy {name!r}; expected one of {', '.join(ev.POLICIES)} "
                        f"or {ev.SB3_PREFIX}NAME_OR_PATH (a saved stable-baselines3 zip)")


def _check_modality(ev, name: str, flag: str = "--modality") -> None:
    if name not in ev.MODALITIES:
        raise UserError(f"{flag}: unknown modality {name!r}; expected one of {', '.join(ev.MODALITIES)}")


def _check_model(ev, modality: str) -> None:
    try:
        ev.check_model(modality)
    except ev.ModelUnavailableError as exc:
        raise UserError(f"{exc}; use --modality oracle for the control-side reference until it is shipped") from None


def _condition_kwargs(args: argparse.Namespace) -> dict:
    """The env keywords of --reverb and --video-degrade that are set (both were checked by argparse)."""
    return {k: v for k, v in (("reverb", args.reverb), ("video_degrade", args.video_degrade)) if v is not None}


# -- navir eval -------------------------------------------------------------------------
def _cmd_eval(args: argparse.Namespace) -> int:
    from agents import evaluate as ev

    _check_policy(ev, args.policy)
    verbs = check_verbs(args.verbs)
    if args.sweep:
        return _cmd_sweep(args, ev, verbs)
    for flag, value in (("--modalities", args.modalities), ("--out-dir", args.out_dir)):
        if value:
            raise UserError(f"{flag} belongs to --sweep; for one run use --modality and --out")
    if args.resume and args.out is None:
        raise UserError("--resume needs --out FILE, the episodes file of the run to resume")
    _check_modality(ev, args.modality)
    snr_text = "-10" if args.snr_db is None else args.snr_db
    if "," in snr_text:
        raise UserError(f"--snr-db {snr_text}: a list of SNRs needs --sweep")
    snr = snr_value(snr_text)
    check_noise(args.noise)
    check_out_file(args.out, "--out")
    _check_model(ev, args.modality)
    video = _video_path(args, Path("episode.mp4"))
    try:
        with backend_of(args, local_workers=1, preload=_EPISODE_MODULES) as backend:
            summary = ev.evaluate(args.episodes, modality=args.modality, snr_db=snr, noise=args.noise,
                                  speakers=args.speakers, verbs=verbs, seed=args.seed,
                                  progress=not args.no_progress, out_jsonl=args.out, policy=args.policy,
                                  resume=args.resume, log=log_line, backend=backend, **_condition_kwargs(args))
    except ev.ModelUnavailableError as exc:  # the file is there but does not load
        raise UserError(str(exc)) from None
    except ValueError as exc:  # evaluate validates everything before its first episode
        raise UserError(str(exc)) from None
    from navir_avsr.runtime.versions import versions

    summary["versions"] = versions("navir", "mujoco", "gymnasium", "numpy", model=summary.get("model"))
    if video is not None:
        summary["video"] = _record_one(video, summary, args.modality, snr, args)
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        print(_human(summary))
    return _crash_status(summary["errors"], summary["episodes"], args.max_crash_rate)


def _crash_status(crashed: int, episodes: int, max_rate: float, where: str = "") -> int:
    """The exit status of a run with ``crashed`` of ``episodes`` crashed: 1 (and why, on stderr) past ``max_rate``."""
    rate = crashed / episodes if episodes else 0.0
    if rate <= max_rate:
        return 0
    print(f"navir: {crashed} of {episodes} episodes{where} crashed ({_pct(rate)}), more than --max-crash-rate "
          f"{max_rate:g}; their errors are in the summary's failures", file=sys.stderr)
    return 1


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _human(s: dict) -> str:
    lines = [
        f"{s['episodes']} episodes, policy {s['policy']}, modality {s['modality']} ({s['model']}), "
        f"SNR {s['snr_db'] if s['snr_db'] is not None else 'clean'} dB {s['noise']}"
        + (f", RT60 {s['reverb']:g} s" if s.get("reverb") is not None else "")
        + (f", {s['video_degrade']} lips" if s.get("video_degrade") is not None else "")
        + f", {s['speakers']} speakers",
        f"success rate {_pct(s['success_rate'])}   command accuracy {_pct(s['command_accuracy'])}   "
        f"success | correct decode {_pct(s['success_given_correct_decode'])}   "
        f"crashed {s['errors']} ({_pct(s['crash_rate'])})",
    ]
    for verb, r in s["per_verb"].items():
        lines.append(f"  {verb:7s} {r['episodes']:4d} episodes  success {_pct(r['success_rate']):>8s}  "
                     f"command accuracy {_pct(r['command_accuracy']):>8s}")
    for f in s["failures"][:10]:
        lines.append(f"  failed: seed {f['seed']} {f.get('sentence')!r}: {f.get('reason')}")
    if len(s["failures"]) > 10:
        lines.append(f"  ... {len(s['failures']) - 10} more failures (see --json or --out)")
    lines.append(f"mujoco {s['mujoco_version']}; mean episode {s['mean_episode_wall_s']} s; "
                 f"total {s['total_wall_s']} s with {s['workers']} worker(s)")
    return "\n".join(lines)


def _cmd_sweep(args: argparse.Namespace, ev, verbs: list[str] | None) -> int:
    from agents.sweep import run_sweep

    if args.out is not None:
        raise UserError("--out writes one run's episodes; a sweep writes its folder, give --out-dir")
    modalities = names(args.modalities) or ["audio", "video", "av"]
    for m in modalities:
        _check_modality(ev, m, "--modalities")
    snr_text = "-20,-15,-10,-5,0,5,10" if args.snr_db is None else args.snr_db
    snrs = snr_values(snr_text)
    if not snrs or any(s is None for s in snrs):
        raise UserError(f"--snr-db {snr_text}: a sweep needs a comma list of numbers of dB")
    if len(set(snrs)) != len(snrs):
        raise UserError(f"--snr-db {snr_text}: repeated values")
    check_noise(args.noise)
    out_dir = args.out_dir or Path("results")
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"--out-dir: {out_dir} is a file")
    video = _video_path(args, out_dir / "episode.mp4")

    try:
        with backend_of(args, local_workers=1, preload=_EPISODE_MODULES) as backend:
            result = run_sweep(out_dir, snrs, modalities, args.episodes, noise=args.noise, speakers=args.speakers,
                               verbs=verbs, seed=args.seed, policy=args.policy, progress=not args.no_progress,
                               resume=args.resume, log=log_line, backend=backend, **_condition_kwargs(args))
    except ValueError as exc:
        raise UserError(str(exc)) from None
    for m, why in result["unavailable"].items():
        log_line(f"sweep: {m}: {why} (reported as 'not available')")
    if video is not None:
        result["video"] = _sweep_video(video, result, args)
    del result["rows"]  # the full rows are in results.jsonl
    if args.json:
        print(json.dumps(result, default=str))
    else:
        print(Path(result["table"]).read_text(encoding="utf-8"))
        print(f"wrote {result['results']}, {result['table']}, {result['plot']}")
    status = _crash_status(result["errors"], result["episodes"], args.max_crash_rate, " (all cells)")
    failed = result["errored_cells"]  # cells whose run raised; a model not shipped is a reported row, not this
    if failed:
        where = ", ".join(f"{c['modality']} at {c['snr_db']:g} dB" for c in failed)
        print(f"navir: {len(failed)} sweep cell{'s' if len(failed) > 1 else ''} failed: {where}; their errors are "
              f"in {result['results']} (--resume runs them again)", file=sys.stderr)
        return 1
    return status


# -- one video of a run (--video) ------------------------------------------------------
def _video_path(args: argparse.Namespace, default: Path) -> Path | None:
    """The --video target, checked (with the GL backend) before the run starts."""
    if args.video is None:
        return None
    path = Path(args.video) if args.video else default
    check_out_file(path, "--video", ".mp4")
    _check_gl()
    return path


def _record_one(path: Path, summary: dict, modality: str, snr, args: argparse.Namespace) -> dict:
    """Re-run one episode of a finished run on camera: its first failure, else its first episode.

    The same seed, command and env settings replay the same episode (layout, phrasing, speaker, room, noise, lips).
    """
    from agents import evaluate as ev
    from agents.render import render_episode
    from navir_avsr.lang.grammar import Command

    failures = [f for f in summary.get("failures", []) if f.get("command")]
    if failures:
        seed, command, why = failures[0]["seed"], Command.from_dict(failures[0]["command"]), "first failure"
    else:
        seed, command, why = args.seed, ev.episode_commands(summary.get("verbs"))[0], "first episode"
    facts = render_episode(path, seed=seed, snr_db=snr, noise=args.noise, speakers=args.speakers,
                           modality=modality, policy=args.policy, command=command, env_kwargs=_condition_kwargs(args))
    facts["chosen"] = why
    return facts


def _sweep_video(path: Path, result: dict, args: argparse.Namespace) -> dict | None:
    """The video of a sweep: the first modality that ran, at the SNR nearest -10 dB (the headline condition)."""
    rows = [r for r in result["rows"] if r.get("status") == "ok"]
    if not rows:
        print("sweep: no modality ran, so no video", file=sys.stderr)
        return None
    first = rows[0]["modality"]
    row = min((r for r in rows if r["modality"] == first), key=lambda r: abs(r["snr_db"] + 10.0))
    return _record_one(path, row, row["modality"], row["snr_db"], args)


# -- navir render -----------------------------------------------------------------------
def _check_gl() -> None:
    import mujoco

    from navir_env.rendering import make_renderer

    try:  # a one-body model: proves an offscreen context works before the episode starts
        renderer, _ = make_renderer(mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>"), 64, 64)
        renderer.close()
    except Exception as exc:  # noqa: BLE001 - any failure here means no video can be made
        raise UserError(f"offscreen rendering does not work here ({exc}); try MUJOCO_GL=egl or MUJOCO_GL=osmesa") \
            from None


def _cmd_render(args: argparse.Namespace) -> int:
    from agents import evaluate as ev
    from agents.render import render_episode
    from navir_avsr.lang.grammar import GrammarError, parse

    check_out_file(args.out, "--out", ".mp4")
    _check_policy(ev, args.policy)
    _check_modality(ev, args.modality)
    check_camera(args.camera)
    if args.width % 2 or args.height % 2 or min(args.width, args.height) < 64:
        raise UserError(f"--width/--height: even numbers of at least 64 pixels, got {args.width}x{args.height}")
    if args.fps is not None and not 1 <= args.fps <= 120:
        raise UserError(f"--fps: expected 1 to 120, got {args.fps}")
    command = None
    if args.sentence is not None:
        command = " ".join(args.sentence.lower().split())
        try:
            parse(command)
        except GrammarError as exc:
            raise UserError(f"--sentence: {exc}") from None
    snr = snr_value(args.snr_db)
    check_noise(args.noise)
    _check_model(ev, args.modality)
    _check_gl()
    try:
        facts = render_episode(args.out, seed=args.seed, snr_db=snr, noise=args.noise, speakers=args.speakers,
                               camera=args.camera, modality=args.modality, policy=args.policy, command=command,
                               width=args.width, height=args.height, fps=args.fps, env_kwargs=_condition_kwargs(args))
    except ev.ModelUnavailableError as exc:
        raise UserError(str(exc)) from None
    print(json.dumps(facts, default=str))
    return 0
