"""``navir train-policy``: train a policy on decoded commands: stable-baselines3 SAC / PPO, or behaviour cloning.

Heavy imports (torch, stable-baselines3, mujoco) happen inside the handler so
``navir --help`` stays fast. Every check of the input (algorithm, verbs,
counts, modality and its shipped model, SNR range, noise, the output folder
and, with ``--resume``, that its run has the same settings) runs before any
env or network is built; a bad input raises :class:`agents.cli.args.UserError`
(the ``navir`` command prints it and exits 2).

    navir train-policy --algo sac --verbs goto --timesteps 200000 --envs 2
    navir train-policy --algo sac --verbs goto --timesteps 400000 --envs 2 --resume   # train on to 400k
    navir eval --policy sb3:runs/sac_goto_av/policy.zip --verbs goto --snr-db -10
    navir train-policy --algo bc --verbs goto --bc-episodes 400 --dagger-iters 4 --dagger-episodes 200

``--algo bc`` behaviour-clones the scripted expert (acting on the decoded
command) into an SB3 SAC actor, with DAgger iterations (:mod:`agents.bc`); it
runs in one process and saves the same kind of ``policy.zip`` + card.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from .args import (
    SubCommands,
    UserError,
    add_speakers_arg,
    check_noise,
    check_verbs,
    count,
    names,
    noise_help,
    positive_int,
    snr_value,
)

__all__ = ["add_commands"]

_ALGOS = ("sac", "ppo", "bc")
_MODALITIES = ("av", "audio", "video", "oracle")
_MAX_ENVS = 64


def add_commands(sub: SubCommands) -> None:
    """Register ``train-policy`` on the top-level ``navir`` parser."""
    t = sub.add_parser(
        "train-policy", help="train a policy on decoded commands (NavirCell-v0): SAC or PPO (stable-baselines3), "
                             "or bc, behaviour cloning of the expert with DAgger",
        description="Train a policy on robot + object state + the recognizer's decoded command (never the clip), "
                    "with the tasks' dense shaping, in K parallel envs; checkpoints, --resume, held-out evaluation, "
                    "a JSONL log and a final policy.zip + policy.json card in --out.")
    t.add_argument("--algo", required=True,
                   help="sac, ppo, or bc (behaviour cloning of the scripted expert on decoded commands + DAgger)")
    t.add_argument("--verbs", required=True, help="comma list of verbs to train on (move,pick,place,goto,rotate)")
    t.add_argument("--timesteps", type=positive_int, default=None,
                   help="sac/ppo (required): total env steps (with --resume: train on until this total)")
    t.add_argument("--envs", type=positive_int, default=1, help=f"parallel envs, one process each when > 1 "
                                                                  f"(default 1, at most {_MAX_ENVS})")
    t.add_argument("--modality", default="av",
                   help="av, audio, video (the shipped recognizer decodes each episode's noisy command) or oracle "
                        "(the true command: a control-side reference only) (default av)")
    t.add_argument("--snr-db", default="-15,0", numbers=True,
                   help="training noise: LO,HI (drawn per episode), one number, or 'clean' (default -15,0)")
    t.add_argument("--noise", default="machinery", help=noise_help())
    add_speakers_arg(t, default="seen", what="training speaker pool")
    t.add_argument("--out", type=Path, default=None, help="run folder (default runs/<algo>_<verbs>_<modality>)")
    t.add_argument("--resume", action="store_true",
                   help="continue the newest checkpoint in --out (bc: after its last finished DAgger iteration)")
    t.add_argument("--seed", type=count, default=0,
                   help="seed of the networks and of the training episodes; training episodes are seeded from "
                        "10000000 + SEED up (agents.sb3.TRAIN_SEED0), never from an evaluation seed (default 0)")
    t.add_argument("--eval-freq", type=count, default=10_000,
                   help="env steps between held-out evaluations; 0 = only at the end (default 10000)")
    t.add_argument("--eval-episodes", type=positive_int, default=20, help="held-out episodes per evaluation")
    t.add_argument("--eval-snr-db", default="-10", numbers=True, help="evaluation SNR in dB or 'clean' (default -10)")
    t.add_argument("--checkpoint-freq", type=positive_int, default=20_000,
                   help="sac/ppo: env steps between checkpoints; one is also saved when the run is stopped (Ctrl-C, "
                        "SIGTERM), for --resume (default %(default)s)")
    b = t.add_argument_group("behaviour cloning (--algo bc)")
    b.add_argument("--bc-episodes", type=positive_int, default=200, help="expert episodes of iteration 0 (default 200)")
    b.add_argument("--dagger-iters", type=count, default=4,
                   help="DAgger iterations after the expert data (default 4)")
    b.add_argument("--dagger-episodes", type=positive_int, default=200,
                   help="learner episodes per DAgger iteration, labelled by the expert (default 200)")
    b.add_argument("--dagger-beta", type=float, default=0.0,
                   help="per-step probability that the expert's action is executed in DAgger rollouts (default 0)")
    b.add_argument("--bc-steps", type=positive_int, default=4000,
                   help="gradient steps (minibatches of 256) of each fit, on all data so far (default 4000)")
    b.add_argument("--bc-net", default="256,256", help="actor hidden layer widths (default 256,256)")
    b.add_argument("--bc-noise", type=float, default=0.3,
                   help="Gaussian noise on the expert's executed actions in the expert rollouts (DART; default 0.3)")
    b.add_argument("--bc-augment", type=count, default=0,
                   help="fit each goto sample also in N copies with another sample's objects, relabelled by the "
                        "expert, and each pick sample with another sample's other objects (more layouts per command "
                        "than episodes run; default 0)")
    b.add_argument("--bc-max-steps", type=positive_int, default=None,
                   help="cut collection episodes after this many steps (default: the env's 300)")
    t.add_argument("--json", action="store_true", help="print the final card as one JSON object")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=_cmd_train_policy)


def _snr_range(text: str):
    parts = names(text) or []
    if len(parts) == 1:
        return snr_value(parts[0])
    if len(parts) != 2:
        raise UserError(f"--snr-db {text!r}: expected LO,HI, one number of dB, or 'clean'")
    lo, hi = (snr_value(p) for p in parts)
    if lo is None or hi is None:
        raise UserError(f"--snr-db {text!r}: a range needs two numbers of dB")
    if lo > hi:
        raise UserError(f"--snr-db {text!r}: LO is above HI")
    return (lo, hi)


def _check(args: argparse.Namespace):
    from agents import evaluate as ev

    if args.algo not in _ALGOS:
        raise UserError(f"--algo: unknown algorithm {args.algo!r}; expected one of {', '.join(_ALGOS)}")
    verbs = check_verbs(args.verbs)
    if args.algo != "bc" and args.timesteps is None:
        raise UserError(f"--algo {args.algo} needs --timesteps")
    if args.algo == "bc":
        if args.envs != 1:
            raise UserError("--algo bc collects in one process; leave --envs at 1")
        if not 0.0 <= args.bc_noise <= 2.0:
            raise UserError(f"--bc-noise {args.bc_noise}: expected 0 to 2")
        if not 0.0 <= args.dagger_beta <= 1.0:
            raise UserError(f"--dagger-beta {args.dagger_beta}: expected a probability in [0, 1]")
        try:
            args.bc_net_arch = tuple(int(w) for w in names(args.bc_net) or [])
        except ValueError:
            args.bc_net_arch = ()
        if not args.bc_net_arch or min(args.bc_net_arch) < 1:
            raise UserError(f"--bc-net {args.bc_net!r}: expected comma-separated positive layer widths")
    if args.envs > _MAX_ENVS:
        raise UserError(f"--envs {args.envs}: at most {_MAX_ENVS} (one process each)")
    if args.modality not in _MODALITIES:
        raise UserError(f"--modality: unknown modality {args.modality!r}; expected one of {', '.join(_MODALITIES)}")
    snr = _snr_range(args.snr_db)
    eval_snr = snr_value(args.eval_snr_db)
    check_noise(args.noise)
    try:
        ev.check_model(args.modality)
    except ev.ModelUnavailableError as exc:
        raise UserError(f"{exc}; train with --modality oracle (a reference) until it is shipped") from None
    out = args.out or Path("runs") / f"{args.algo}_{'-'.join(verbs)}_{args.modality}"
    return verbs, snr, eval_snr, out


def _cmd_train_policy(args: argparse.Namespace) -> int:
    verbs, snr, eval_snr, out = _check(args)
    if args.algo == "bc":
        return _cmd_bc(args, verbs, snr, eval_snr, out)
    from agents import sb3

    common = dict(modality=args.modality, resume=args.resume, eval_freq=args.eval_freq,
                  eval_episodes=args.eval_episodes, checkpoint_freq=args.checkpoint_freq, snr_db=snr,
                  noise=args.noise, speakers=args.speakers, seed=args.seed)
    try:
        sb3.check_run(args.algo, verbs, args.timesteps, args.envs, out, **common)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    try:
        card = sb3.train(args.algo, verbs, args.timesteps, args.envs, out, eval_snr_db=eval_snr,
                         progress=not args.no_progress, command=_command_line(args, out), **common)
    except KeyboardInterrupt:
        print(f"navir train-policy: interrupted; a checkpoint is in {out / 'checkpoints'}; "
              f"continue with the same command and --resume", file=sys.stderr)
        return 130
    _print_card(card, out, args.json, "steps",
                f"decoding took {card['decode_timing_last_run'].get('decode_share_of_wall')} of the wall time\n")
    return 0


def _print_card(card: dict, out: Path, as_json: bool, unit: str, extra: str = "") -> None:
    """The run's card as JSON, or a summary with the eval command that reproduces its held-out figure."""
    if as_json:
        print(json.dumps(card, default=str))
        return
    s = card["success"]
    print(f"{card['algo']} on {','.join(card['verbs'])} ({card['modality']}): {card['timesteps']} {unit} in "
          f"{card['wall_s_total']} s; held-out success {100 * s['success_rate']:.1f} % over {s['episodes']} "
          f"episodes at {s['condition']['snr_db']} dB, {s['condition']['speakers']} speakers\n"
          f"{extra}wrote {out / 'policy.zip'} and {out / 'policy.json'}; evaluate with:\n"
          f"  {s['equivalent_eval_command']}")


def _cmd_bc(args: argparse.Namespace, verbs, snr, eval_snr, out: Path) -> int:
    from agents import bc

    common = dict(modality=args.modality, episodes=args.bc_episodes, dagger_iters=args.dagger_iters,
                  dagger_episodes=args.dagger_episodes, beta=args.dagger_beta, steps=args.bc_steps,
                  net_arch=args.bc_net_arch, eval_episodes=args.eval_episodes, snr_db=snr, noise=args.noise,
                  speakers=args.speakers, seed=args.seed, max_steps=args.bc_max_steps,
                  action_noise=args.bc_noise, augment=args.bc_augment, resume=args.resume)
    try:
        bc.check_bc(verbs, out, **common)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    try:
        card = bc.train_bc(verbs, out, eval_snr_db=eval_snr, progress=not args.no_progress,
                           command=_command_line(args, out), **common)
    except KeyboardInterrupt:
        print(f"navir train-policy: interrupted; the last finished iteration is in {out / 'checkpoint'}; "
              f"continue with the same command and --resume", file=sys.stderr)
        return 130
    _print_card(card, out, args.json, "labelled steps")
    return 0


def _command_line(args: argparse.Namespace, out: Path) -> str:
    """The command for the card: as typed when run as ``navir``, else rebuilt from ``args``."""
    if sys.argv and Path(sys.argv[0]).name == "navir":
        return shlex.join(["navir", *sys.argv[1:]])
    return _as_command(args, out)


def _as_command(args: argparse.Namespace, out: Path) -> str:
    """The navir command line equivalent to ``args`` (for the card when not run as ``navir``)."""
    parts = ["navir", "train-policy", "--algo", args.algo, "--verbs", args.verbs]
    if args.algo == "bc":
        parts += ["--bc-episodes", str(args.bc_episodes), "--dagger-iters", str(args.dagger_iters),
                  "--dagger-episodes", str(args.dagger_episodes), "--dagger-beta", str(args.dagger_beta),
                  "--bc-steps", str(args.bc_steps), "--bc-net", args.bc_net,
                  "--bc-noise", str(args.bc_noise)]
        if args.bc_augment:
            parts += ["--bc-augment", str(args.bc_augment)]
        if args.bc_max_steps is not None:
            parts += ["--bc-max-steps", str(args.bc_max_steps)]
        parts += ["--eval-episodes", str(args.eval_episodes), f"--eval-snr-db={args.eval_snr_db}"]
    else:
        parts += ["--timesteps", str(args.timesteps), "--envs", str(args.envs)]
    parts += ["--modality", args.modality, f"--snr-db={args.snr_db}", "--noise", args.noise,
              "--speakers", args.speakers, "--out", str(out), "--seed", str(args.seed)]
    return shlex.join(parts + (["--resume"] if args.resume else []))
