"""``navir demos``: record episodes of a policy as a Minari dataset (:mod:`agents.demos`).

    navir demos --episodes 1000 --policy scripted --modality av --snr-db -10 --out demos/navir-av-v0
    navir demos --episodes 1000 --out demos/navir-av-v0 --resume        # continue a killed run
    MINARI_DATASETS_PATH=demos python -c "import minari; print(minari.load_dataset('navir-av-v0'))"
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .args import (
    SubCommands,
    UserError,
    add_backend_args,
    add_speakers_arg,
    backend_of,
    check_noise,
    check_verbs,
    log_line,
    noise_help,
    positive_int,
    snr_value,
)

__all__ = ["add_commands"]


def add_commands(sub: SubCommands) -> None:
    """Register ``demos`` on the top-level ``navir`` parser."""
    d = sub.add_parser(
        "demos", help="record a policy's episodes as a Minari dataset (observations as the policy saw them)",
        description="Run the episodes 'navir eval' would run with these settings and write them, step by step, "
                    "as a Minari dataset folder (HDF5): minari.MinariDataset(OUT/'data') reads it offline, "
                    "recover_environment() rebuilds the env with its command wrapper and recognizer.")
    d.add_argument("--out", type=Path, required=True, help="the dataset folder to create (must not exist)")
    d.add_argument("--episodes", type=positive_int, default=100, help="episodes (default 100)")
    d.add_argument("--policy", default="scripted",
                   help="scripted, reactive (its feedback-law twin, the teacher of BC), or sb3:NAME_OR_PATH "
                        "(default scripted)")
    d.add_argument("--modality", default="av", help="av, audio, video or oracle (default av)")
    d.add_argument("--snr-db", default="-10", numbers=True, help="noise SNR in dB, or 'clean' (default -10)")
    d.add_argument("--noise", default="machinery", help=noise_help())
    add_speakers_arg(d, default="unseen")
    d.add_argument("--verbs", default=None, help="comma list of verbs to cover (default all)")
    d.add_argument("--seed", type=int, default=0, help="episode i uses seed + i (default 0)")
    d.add_argument("--keep-clips", action="store_true",
                   help="also write each episode's noisy clip (audio + lip frames) to OUT/clips/")
    d.add_argument("--resume", action="store_true",
                   help="continue the killed run whose finished episodes are in OUT.partial (same settings)")
    d.add_argument("--workers", type=positive_int, default=None,
                   help="worker processes (default 1), or with --backend ray actors (default: the cluster's CPUs)")
    add_backend_args(d)
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.set_defaults(func=_cmd_demos)


def _cmd_demos(args: argparse.Namespace) -> int:
    from agents import demos

    verbs = check_verbs(args.verbs)
    snr = snr_value(args.snr_db)
    check_noise(args.noise)
    try:
        demos.check_new_dataset(args.out)  # before a Ray cluster is started for nothing
    except demos.DemosError as exc:
        raise UserError(f"--out: {exc}") from None
    try:
        with backend_of(args, local_workers=1, preload=("agents.demos",)) as backend:
            summary = demos.write_demos(args.out, args.episodes, policy=args.policy, modality=args.modality,
                                        snr_db=snr, noise=args.noise, speakers=args.speakers, verbs=verbs,
                                        seed=args.seed, keep_clips=args.keep_clips, resume=args.resume,
                                        backend=backend, progress=not args.no_progress, log=log_line)
    except (demos.DemosError, demos.ModelUnavailableError) as exc:
        raise UserError(str(exc)) from None
    except RuntimeError as exc:  # an episode failed: the finished ones are kept for --resume
        log_line(f"navir: {exc}")
        return 1
    print(json.dumps(summary, default=str))
    return 0
