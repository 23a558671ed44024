"""Where a NavirCell-v0 step and reset spend their time, through ``gym.make`` with its default wrappers.

    python bench/env_profile.py [--steps 3000] [--resets 60] [--json out.json] [--markdown out.md]

Each part of ``step`` and ``reset`` is timed by wrapping the function that does it
(the wrapper costs about half a microsecond per call, listed as ``timer overhead``);
what no wrapper covers is ``rest`` (action checks, the episode's bookkeeping in
``NavirCellEnv.step``, building ``info``'s dict). ``wrappers`` is the time
between the outer ``env.step`` (TimeLimit / OrderEnforcing / PassiveEnvChecker)
and ``NavirCellEnv.step``.

``physics floor`` replays ``mj_step(nstep=n_substeps)`` alone on copies of the
states the run stepped from (``mujoco.MjData`` copies taken, untimed, before the
physics of every 30th step), so it is the same simulation without anything else in
between.

Runs for both control modes, seeded random actions (``ee``: uniform in the action
box; ``joint``: targets jittered about the measured joints, since uniform joint targets
slam the arm into the table), an episode cut at 300 steps (the registered limit)
or on success. Resets are timed for a clip the operator holds in memory, one read
back from its disk cache, and a fresh synthesis (an empty cache). Run it on an idle
machine for absolute numbers; the shares are what the load changes least.
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import os
import platform
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

if importlib.util.find_spec("navir_env") is None:  # not installed: this checkout (an A/B run sets its own tree)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402


class Sections:
    """Exclusive wall time per named section, from wrapped callables.

    A section nested in another (``Task.evaluate`` calling ``Task.update``) is
    subtracted from its parent, so the sections add up to the time they cover.
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._children: list[float] = [0.0]  # time spent in nested sections, per open section
        self._undo: list[Callable[[], None]] = []

    def wrap(self, owner, attr: str, name: str) -> None:
        """Replace ``owner.attr`` (an instance's or a module's callable) by a timed twin."""
        inner = getattr(owner, attr)
        seconds, calls, children = self.seconds, self.calls, self._children

        def timed(*args, **kwargs):
            children.append(0.0)
            t = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - t
                nested = children.pop()
                seconds[name] += elapsed - nested
                calls[name] += 1
                children[-1] += elapsed

        had = attr in vars(owner)
        setattr(owner, attr, timed)
        self._undo.append(lambda: setattr(owner, attr, inner) if had else delattr(owner, attr))

    def unwrap(self) -> None:
        for undo in reversed(self._undo):
            undo()
        self._undo.clear()


def _timer_overhead() -> float:
    """Seconds one wrapped call adds (a wrapped no-op minus the bare one)."""
    s = Sections()

    class Box:
        @staticmethod
        def f():
            return None

    box = Box()
    box.f = Box.f
    n = 20000
    t = time.perf_counter()
    for _ in range(n):
        box.f()
    bare = time.perf_counter() - t
    s.wrap(box, "f", "f")
    t = time.perf_counter()
    for _ in range(n):
        box.f()
    return max(0.0, (time.perf_counter() - t - bare) / n)


def _actions(env, control: str, rng: np.random.Generator):
    """An endless stream of actions for ``env`` (see the module docstring)."""
    space = env.action_space
    if control == "ee":
        while True:
            yield rng.uniform(space.low, space.high).astype(np.float32)
    while True:
        q = np.asarray(env.unwrapped.arm.q(env.unwrapped.data), float)
        q = np.clip(q + rng.normal(0.0, 0.08, 6), space.low[:6], space.high[:6])
        yield np.concatenate([q, [rng.uniform(0.0, space.high[6])]]).astype(np.float32)


def profile_steps(control: str, steps: int, seed: int = 0) -> dict:
    """Per-step milliseconds of every part of ``env.step`` (see the module docstring)."""
    import gymnasium as gym

    import navir_env  # noqa: F401  (registers NavirCell-v0)

    env = gym.make("NavirCell-v0", control=control, snr_db=-10.0)
    base = env.unwrapped
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = _actions(env, control, rng)
    for _ in range(50):  # warm caches and the first-call checks of the wrappers
        _, _, te, tr, _ = env.step(next(actions))
        if te or tr:
            env.reset()

    s = Sections()
    snapshots: list[mujoco.MjData] = []
    s.wrap(base, "step", "NavirCellEnv.step")
    if control == "ee":
        s.wrap(base.controller, "step", "IK: target, ctrl (EEController.step)")
        s.wrap(base.controller, "solve", "IK: QP (EEController.solve)")
    s.wrap(base, "_physics_fault", "physics-fault check")
    s.wrap(base, "_obs", "observation")
    s.wrap(base, "_info", "info")
    s.wrap(base.cell, "poses", "Cell.poses")
    real_step = mujoco.mj_step
    s.wrap(mujoco, "mj_step", "physics (mj_step)")
    timed_step = mujoco.mj_step
    count = [0]

    def physics(m, d, nstep=1):  # keeps a copy of every 30th step's state, outside the timed call
        if nstep == base.n_substeps:
            count[0] += 1
            if count[0] % 30 == 0:
                snapshots.append(copy.copy(d))
        timed_step(m, d, nstep=nstep)

    mujoco.mj_step = physics
    task_parts = ("update", "evaluate", "reward", "disturbed")
    wrapped_task = None
    total = 0.0
    resets = 0
    try:
        for _ in range(steps):
            if base.task is not wrapped_task:  # a reset made a new task: time its parts too
                for part in task_parts:
                    s.wrap(base.task, part, f"task: {part}")
                wrapped_task = base.task
            a = next(actions)
            t = time.perf_counter()
            _, _, te, tr, _ = env.step(a)
            total += time.perf_counter() - t
            if te or tr:  # a reset is not a step: keep its calls out of the sections
                seconds, calls = dict(s.seconds), dict(s.calls)
                env.reset()
                s.seconds.clear(), s.calls.clear()
                s.seconds.update(seconds), s.calls.update(calls)
                resets += 1
    finally:
        s.unwrap()
        mujoco.mj_step = real_step
    env.close()

    floor = []
    for d in snapshots:
        t = time.perf_counter()
        real_step(base.model, d, nstep=base.n_substeps)
        floor.append(time.perf_counter() - t)

    per = {k: 1e3 * v / steps for k, v in s.seconds.items()}
    timer = 1e3 * _timer_overhead() * sum(s.calls.values()) / steps
    parts = {k: per[k] for k in ("physics (mj_step)", "IK: QP (EEController.solve)",
                                 "IK: target, ctrl (EEController.step)", "physics-fault check", "Cell.poses",
                                 "task: update", "task: evaluate", "task: reward", "task: disturbed",
                                 "observation", "info") if k in per}
    out = {
        "control": control,
        "steps": steps,
        "resets_during": resets,
        "step_ms": round(1e3 * total / steps, 4),
        "parts_ms": {k: round(v, 4) for k, v in parts.items()},
        "rest_ms": round(per["NavirCellEnv.step"] - timer, 4),
        "wrappers_ms": round(1e3 * total / steps - sum(per.values()), 4),
        "timer_overhead_ms": round(timer, 4),
        "physics_floor_ms": round(1e3 * float(np.mean(floor)), 4),
    }
    physics_ms = parts["physics (mj_step)"]
    out["step_over_physics"] = round(out["step_ms"] / physics_ms, 3)
    out["overhead_over_physics"] = round((out["step_ms"] - physics_ms) / physics_ms, 3)
    out["physics_share"] = round(physics_ms / out["step_ms"], 3)
    return out


def profile_resets(control: str, resets: int, seed: int = 100) -> dict:
    """Per-reset milliseconds of every part of ``env.reset``: fresh synthesis, memory- and disk-cached clip."""
    import gymnasium as gym

    import navir_avsr.speech.noise as noise_module
    import navir_env  # noqa: F401
    import navir_env.env as env_module

    out: dict = {"control": control, "resets": resets}
    with tempfile.TemporaryDirectory() as cache:
        env = None
        for kind in ("fresh_synthesis", "memory_cached_clip", "disk_cached_clip"):
            if kind != "memory_cached_clip":  # memory: the fresh run's env again, its clips now in memory
                if env is not None:
                    env.close()
                env = gym.make("NavirCell-v0", control=control, snr_db=-10.0, cache_dir=cache)
                env.reset(seed=0)  # imports and first-call checks (seed 0 is not among the measured)
            base = env.unwrapped
            s = Sections()
            real_make = env_module.make_task

            def make(*a, **k):
                task = real_make(*a, **k)
                s.wrap(task, "setup", "task setup (layout, arm, forward)")
                s.wrap(task, "_setup_task", "task setup: place grasp (IK + settle)")
                return task

            env_module.make_task = make
            s.wrap(base, "reset", "NavirCellEnv.reset (rest)")
            s.wrap(env_module, "make_task", "make_task")
            s.wrap(env_module, "sample_layout", "layout draw")
            s.wrap(base, "_choose_command", "command and phrasing")
            s.wrap(base.controller, "reset", "controller reset")
            s.wrap(base, "_make_clip", "clip: checks and padding")
            s.wrap(base.clip_source, "clean_clip", "clip: clean clip (synthesis or cache)")
            s.wrap(noise_module, "add_noise", "clip: noise (generate and mix)")
            s.wrap(base, "_obs", "observation")
            s.wrap(base, "_info", "info")
            t = time.perf_counter()
            try:
                for i in range(resets):
                    env.reset(seed=seed + i)
            finally:
                s.unwrap()
                env_module.make_task = real_make
            total = time.perf_counter() - t
            per = {k: round(1e3 * v / resets, 4) for k, v in s.seconds.items()}
            out[kind] = {"reset_ms": round(1e3 * total / resets, 3), "parts_ms": per}
        env.close()
    return out


def markdown(result: dict) -> str:
    """The profile as Markdown tables."""
    lines = []
    for st in result["steps"]:
        lines += [f"### step, control={st['control']} ({st['steps']} steps, {st['resets_during']} resets)", "",
                  "| part | ms / step | share |", "|---|---:|---:|"]
        rows = list(st["parts_ms"].items()) + [("rest (NavirCellEnv.step itself: checks, ctrl, dicts)", st["rest_ms"]),
                                                ("gym.make wrappers", st["wrappers_ms"]),
                                                ("timer overhead", st["timer_overhead_ms"])]
        for k, v in rows:
            lines.append(f"| {k} | {v:.4f} | {100 * v / st['step_ms']:.1f} % |")
        lines += [f"| **step** | **{st['step_ms']:.4f}** | 100 % |", "",
                  f"Physics floor (mj_step alone on copies of the same states): {st['physics_floor_ms']:.4f} ms; "
                  f"step / physics {st['step_over_physics']}, overhead / physics {st['overhead_over_physics']}.", ""]
    for rs in result["resets"]:
        for kind in ("memory_cached_clip", "disk_cached_clip", "fresh_synthesis"):
            r = rs[kind]
            lines += [f"### reset, control={rs['control']}, {kind.replace('_', ' ')}: {r['reset_ms']:.3f} ms", "",
                      "| part | ms / reset |", "|---|---:|"]
            lines += [f"| {k} | {v:.4f} |" for k, v in r["parts_ms"].items()] + [""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--resets", type=int, default=60)
    ap.add_argument("--controls", default="ee,joint")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--markdown", type=Path, default=None)
    args = ap.parse_args(argv)
    controls = args.controls.split(",")
    result = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "mujoco": mujoco.__version__,
                    "load_average_1min_start": round(os.getloadavg()[0], 2)},
        "steps": [profile_steps(c, args.steps) for c in controls],
        "resets": [profile_resets(c, args.resets) for c in controls],
    }
    result["machine"]["load_average_1min_end"] = round(os.getloadavg()[0], 2)
    text = json.dumps(result, indent=1)
    if args.json:
        args.json.write_text(text + "\n")
    if args.markdown:
        args.markdown.write_text(markdown(result) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
