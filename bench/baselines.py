"""Baseline curves: SAC and PPO success against env steps, and behaviour cloning against the number of demos.

    python bench/baselines.py rl  [--algos sac,ppo] [--verbs goto,pick] [--seeds 0,1,2] [--timesteps 20000]
    python bench/baselines.py bc  [--verbs move,pick,place,goto,rotate] [--demos 25,50,100,200,400]
    python bench/baselines.py report [--runs runs/baselines] [--out docs/baselines]

``rl`` trains one run per (algorithm, verb, seed) with :func:`agents.sb3.train` (dense reward, the
default hyperparameters, commands decoded by the shipped ``av`` recognizer, training speakers at
-15..0 dB) and evaluates it every ``--eval-freq`` env steps on held-out episodes (unseen speakers,
-10 dB). ``bc`` fits :func:`agents.bc.train_bc` to N demonstrations of the reactive expert per verb, no
DAgger, and evaluates it the same way. Each run is a folder under ``--runs``; a finished one is
skipped and a cut SB3 run resumes, so the command can be rerun after an interruption.

``report`` reads those folders and writes ``results.md`` (a Markdown table), ``curves.png`` (matplotlib)
and ``curves.json`` (the plotted numbers) into ``--out``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections.abc import Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RL_DIR, BC_DIR = "rl", "bc"


def _csv(cast):
    return lambda s: tuple(cast(v) for v in s.split(",") if v)


def run_rl(runs: Path, algos: Sequence[str], verbs: Sequence[str], seeds: Sequence[int], timesteps: int,
           eval_freq: int, eval_episodes: int) -> None:
    from agents import sb3

    for algo, verb, seed in itertools.product(algos, verbs, seeds):
        out = runs / RL_DIR / f"{algo}_{verb}_s{seed}"
        if (out / "policy.json").is_file():
            continue
        print(f"{algo} {verb} seed {seed} -> {out}", file=sys.stderr, flush=True)
        sb3.train(algo, [verb], timesteps, 1, out, resume=out.is_dir() and any(out.iterdir()),
                  eval_freq=eval_freq, eval_episodes=eval_episodes, seed=seed, progress=False,
                  command=f"python bench/baselines.py rl --algos {algo} --verbs {verb} --seeds {seed} "
                          f"--timesteps {timesteps} --eval-freq {eval_freq} --eval-episodes {eval_episodes}")


def run_bc(runs: Path, verbs: Sequence[str], demos: Sequence[int], seeds: Sequence[int], eval_episodes: int,
           steps: int) -> None:
    import shutil

    from agents import bc

    for verb, n, seed in itertools.product(verbs, demos, seeds):
        out = runs / BC_DIR / f"{verb}_n{n}_s{seed}"
        if (out / "policy.json").is_file():
            continue
        if out.exists():
            shutil.rmtree(out)  # a cut run (one short iteration, no DAgger) starts again
        print(f"bc {verb} {n} demos seed {seed} -> {out}", file=sys.stderr, flush=True)
        bc.train_bc([verb], out, episodes=n, dagger_iters=0, steps=steps, augment=2, action_noise=0.2,
                    eval_episodes=eval_episodes, seed=seed, progress=False,
                    command=f"python bench/baselines.py bc --verbs {verb} --demos {n} --seeds {seed} "
                            f"--eval-episodes {eval_episodes} --steps {steps}")


def _events(log: Path, event: str) -> list[dict]:
    if not log.is_file():
        return []
    rows = []
    for line in log.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue  # a torn last line of a cut run
        if row.get("event") == event:
            rows.append(row)
    return rows


def collect(runs: Path) -> dict:
    """The plotted numbers: ``rl[algo][verb]`` = list of (seed, [(timesteps, success_rate), ...]) and
    ``bc[verb]`` = list of (demos, seed, success_rate), from the run folders under ``runs``."""
    rl: dict = {}
    for folder in sorted((runs / RL_DIR).glob("*_s*")):
        algo, verb, seed = folder.name.rsplit("_", 2)
        curve = [(int(e["timesteps"]), float(e["success_rate"])) for e in _events(folder / "log.jsonl", "eval")]
        if curve:
            rl.setdefault(algo, {}).setdefault(verb, []).append((int(seed[1:]), sorted(curve)))
    bcs: dict = {}
    for folder in sorted((runs / BC_DIR).glob("*_n*_s*")):
        verb, n, seed = folder.name.rsplit("_", 2)
        ev = _events(folder / "log.jsonl", "eval")
        if ev:
            bcs.setdefault(verb, []).append((int(n[1:]), int(seed[1:]), float(ev[-1]["success_rate"])))
    for rows in bcs.values():
        rows.sort()
    return {"rl": rl, "bc": bcs}


def table(data: dict) -> str:
    """``results.md``: the final success of every RL run (mean over seeds) and of BC per number of demos."""
    import numpy as np

    lines = ["| algorithm | verb | seeds | env steps | held-out success per seed | mean |", "|---|---|---|---|---|---|"]
    for algo, verbs in sorted(data["rl"].items()):
        for verb, runs in sorted(verbs.items()):
            finals = [curve[-1] for _, curve in runs]
            steps = max(t for t, _ in finals)
            lines.append(f"| {algo.upper()} | {verb} | {len(runs)} | {steps} | "
                         f"{', '.join(f'{s:.2f}' for _, s in finals)} | {np.mean([s for _, s in finals]):.2f} |")
    lines += ["", "| BC (reactive expert, no DAgger) | " + " | ".join(["demos", "held-out success"]) + " |",
              "|---|---|---|"]
    for verb, rows in sorted(data["bc"].items()):
        for n, seed, s in rows:
            lines.append(f"| {verb} (seed {seed}) | {n} | {s:.2f} |")
    return "\n".join(lines) + "\n"


def plot(data: dict, path: Path) -> None:
    """``curves.png``: RL success against env steps (one line per seed) and BC success against demos."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(algo, verb) for algo in sorted(data["rl"]) for verb in sorted(data["rl"][algo])]
    fig, axes = plt.subplots(1, len(panels) + 1, figsize=(3.2 * (len(panels) + 1), 3.0), squeeze=False)
    for ax, (algo, verb) in zip(axes[0], panels):
        for seed, curve in data["rl"][algo][verb]:
            ax.plot([t for t, _ in curve], [s for _, s in curve], marker=".", label=f"seed {seed}")
        ax.set(title=f"{algo.upper()} {verb}", xlabel="env steps", ylabel="held-out success", ylim=(-0.02, 1.02))
        ax.legend(fontsize=7)
    ax = axes[0][-1]
    for verb, rows in sorted(data["bc"].items()):
        ax.plot([n for n, _, _ in rows], [s for _, _, s in rows], marker="o", label=verb)
    ax.set(title="BC", xlabel="demonstrations", ylabel="held-out success", xscale="log", ylim=(-0.02, 1.02))
    demos = sorted({n for rows in data["bc"].values() for n, _, _ in rows})
    if demos:
        from matplotlib.ticker import NullFormatter

        ax.set_xticks(demos, [str(n) for n in demos])
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(runs: Path, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    data = collect(runs)
    (out / "curves.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    (out / "results.md").write_text(table(data), encoding="utf-8")
    plot(data, out / "curves.png")
    return data


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("rl", "bc", "report"))
    p.add_argument("--runs", type=Path, default=Path("runs/baselines"))
    p.add_argument("--out", type=Path, default=Path("docs/baselines"))
    p.add_argument("--algos", type=_csv(str), default=("sac", "ppo"))
    p.add_argument("--verbs", type=_csv(str), default=None)
    p.add_argument("--seeds", type=_csv(int), default=None)
    p.add_argument("--timesteps", type=int, default=20_000)
    p.add_argument("--eval-freq", type=int, default=5_000)
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--demos", type=_csv(int), default=(25, 50, 100, 200, 400))
    p.add_argument("--steps", type=int, default=4000, help="bc: gradient steps of the fit")
    args = p.parse_args(argv)
    if args.what == "rl":
        run_rl(args.runs, args.algos, args.verbs or ("goto", "pick"), args.seeds or (0, 1, 2), args.timesteps,
               args.eval_freq, args.eval_episodes)
    elif args.what == "bc":
        run_bc(args.runs, args.verbs or ("move", "pick", "place", "goto", "rotate"), args.demos,
               args.seeds or (0,), args.eval_episodes, args.steps)
    else:
        print(table(report(args.runs, args.out)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
