"""Record NavirCell-v0 trajectories (obs, reward, flags, info) for fixed seeds and actions: the golden file.

    python bench/env_golden.py [--out tests/data/env_golden.npz]

``tests/navir_env/test_env_golden.py`` records the same episodes with the code as it is and
compares them with the file, so a speed-up that changes what the env does fails
there. The file was written before the issue-16 speed-ups (it is the reference
for "behaviour unchanged").

Episodes (every one through ``gym.make`` with its default wrappers, a clip source
that draws from the episode's rng so the command observation is covered too):

- ``ee_<verb>``: ``control="ee"``, dense reward, seeded uniform random actions;
- ``ee_sparse_<seed>``: ``control="ee"``, sparse reward, random command;
- ``joint_<verb>``: ``control="joint"``, dense reward, joint targets jittered about
  the measured joints and a random opening;
- ``joint_wild``: ``control="joint"``, actions sampled from the whole action space;
- ``fault``: a state no integrator survives, mid-episode (the physics-fault path);
- ``scripted_<verb>`` and ``scripted_<seed>`` (a command the env draws): the scripted expert on the
  oracle command, to the episode's end.

Bit equality depends on the floating-point stack (MuJoCo, NumPy, mink, daqp builds):
the file stores their versions, and the test compares bit for bit only where they match.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "env_golden.npz"
VERB_COMMANDS = {
    "move": {"verb": "move", "object": "blue_cube", "location": "box"},
    "place": {"verb": "place", "object": "mouse", "location": "bin"},
    "pick": {"verb": "pick", "object": "battery"},
    "goto": {"verb": "goto", "object": "white_ball"},
    "rotate": {"verb": "rotate", "object": "yellow_cube"},
}
RANDOM_STEPS = 50
SCRIPTED_SEEDS = tuple(range(60, 72))


def tagged_clip(sentence: str, rng: np.random.Generator):
    """A clip that depends on the episode's clip rng and the sentence (no speech synthesis)."""
    from navir_avsr.media.spec import LIP_SHAPE

    n = 1000 + int(rng.integers(500))
    audio = (rng.standard_normal(n) * 0.01).astype(np.float32)
    frames = np.full((len(sentence.split()) * 3,) + LIP_SHAPE, 100 + len(sentence) % 100, np.uint8)
    return audio, frames, {"speaker": "golden"}


def versions() -> dict[str, str]:
    """The floating-point stack a golden file is valid for."""
    from importlib.metadata import version

    import daqp  # noqa: F401
    import mink
    import mujoco

    return {"mujoco": mujoco.__version__, "numpy": np.__version__, "mink": mink.__version__
            if hasattr(mink, "__version__") else version("mink"), "daqp": version("daqp")}


class _Recorder:
    def __init__(self) -> None:
        self.robot: list[np.ndarray] = []
        self.objects: list[np.ndarray] = []
        self.reward: list[float] = []
        self.flags: list[tuple[bool, bool, bool, bool]] = []
        self.text: list[str] = []
        self.command = hashlib.sha256()

    def add(self, obs, info, reward=0.0, terminated=False, truncated=False) -> None:
        self.robot.append(np.asarray(obs["robot"]).copy())
        self.objects.append(np.asarray(obs["objects"]).copy())
        self.reward.append(float(reward))
        self.flags.append((bool(terminated), bool(truncated), bool(info["is_success"]),
                           bool(info.get("physics_fault", False))))
        self.text.append(f"{info['reason']}|{','.join(info['disturbed'])}|{info['sentence']}|{info['command']}")
        command = obs["command"]
        for key in sorted(command) if isinstance(command, dict) else ():
            self.command.update(np.ascontiguousarray(command[key]).tobytes())
        if not isinstance(command, dict):
            self.command.update(np.ascontiguousarray(command).tobytes())

    def arrays(self, name: str) -> dict[str, np.ndarray]:
        return {f"{name}/robot": np.stack(self.robot), f"{name}/objects": np.stack(self.objects),
                f"{name}/reward": np.array(self.reward), f"{name}/flags": np.array(self.flags),
                f"{name}/text": np.array(self.text), f"{name}/command_sha256": np.array(self.command.hexdigest())}


def _make(**kwargs):
    import gymnasium as gym

    import navir_env  # noqa: F401  (registers NavirCell-v0)

    return gym.make("NavirCell-v0", clip_source=tagged_clip, **kwargs)


def _random_episode(env, seed: int, options, actions) -> _Recorder:
    rec = _Recorder()
    obs, info = env.reset(seed=seed, options=options)
    rec.add(obs, info)
    for a in actions(obs):
        obs, reward, terminated, truncated, info = env.step(a)
        rec.add(obs, info, reward, terminated, truncated)
        if terminated or truncated:
            break
    return rec


def _uniform(seed: int, size: int, low=-1.0, high=1.0):
    rng = np.random.default_rng(seed)
    return lambda obs: (rng.uniform(low, high, size).astype(np.float32) for _ in range(RANDOM_STEPS))


def _jitter(env, seed: int):
    from navir_env.obs import JOINT_POS

    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high

    def actions(first_obs):
        q = np.asarray(first_obs["robot"][JOINT_POS], np.float64)
        for _ in range(RANDOM_STEPS):
            q = np.clip(q + rng.normal(0.0, 0.08, 6), low[:6], high[:6])
            yield np.concatenate([q, [rng.uniform(0.0, high[6])]]).astype(np.float32)
    return actions


def _scripted_episode(env, expert, seed: int, options) -> _Recorder:
    rec = _Recorder()
    expert.reset()
    obs, info = env.reset(seed=seed, options=options)
    rec.add(obs, info)
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(expert.act(obs))
        rec.add(obs, info, reward, terminated, truncated)
        done = terminated or truncated
    return rec


def record() -> dict[str, np.ndarray]:
    """Every golden episode as ``{"<episode>/<field>": array}`` (see the module docstring)."""
    from agents.oracle import OracleCommand
    from agents.scripted import ScriptedExpert

    out: dict[str, np.ndarray] = {}
    env = _make(control="ee", reward_type="dense")
    for i, (verb, command) in enumerate(VERB_COMMANDS.items()):
        out.update(_random_episode(env, 10 + i, {"command": command}, _uniform(10 + i, 5)).arrays(f"ee_{verb}"))
    env.close()
    env = _make(control="ee")
    for seed in (3, 4):
        out.update(_random_episode(env, seed, None, _uniform(seed, 5)).arrays(f"ee_sparse_{seed}"))
    env.close()
    env = _make(control="joint", reward_type="dense")
    for i, (verb, command) in enumerate(VERB_COMMANDS.items()):
        out.update(_random_episode(env, 20 + i, {"command": command}, _jitter(env, 20 + i)).arrays(f"joint_{verb}"))
    space = env.action_space
    wild = np.random.default_rng(30)
    out.update(_random_episode(env, 30, None, lambda obs: (wild.uniform(space.low, space.high).astype(np.float32)
                                                         for _ in range(RANDOM_STEPS))).arrays("joint_wild"))
    env.close()

    env = _make(control="ee")
    rec = _Recorder()
    obs, info = env.reset(seed=40)
    rec.add(obs, info)
    for k in range(8):
        if k == 5:
            env.unwrapped.data.qvel[:] = 1e12
        obs, reward, terminated, truncated, info = env.step(np.array([0.3, -0.2, 0.1, 0.0, 0.5], np.float32))
        rec.add(obs, info, reward, terminated, truncated)
        if truncated:
            obs, info = env.reset(seed=41)
            rec.add(obs, info)
    out.update(rec.arrays("fault"))
    env.close()

    env = OracleCommand(_make(control="ee"))
    expert = ScriptedExpert()
    for i, (verb, command) in enumerate(VERB_COMMANDS.items()):
        out.update(_scripted_episode(env, expert, 50 + i, {"command": command}).arrays(f"scripted_{verb}"))
    for seed in SCRIPTED_SEEDS:  # commands the env draws: other objects, containers and poses
        out.update(_scripted_episode(env, expert, seed, None).arrays(f"scripted_{seed}"))
    env.close()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    arrays = record()
    meta = {f"meta/{k}": np.array(v) for k, v in versions().items()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays, **meta)
    names = sorted({k.split("/")[0] for k in arrays})
    steps = sum(len(arrays[f"{n}/reward"]) for n in names)
    print(f"wrote {args.out}: {len(names)} episodes, {steps} records, {args.out.stat().st_size / 1024:.0f} KiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
