"""Time one SAC gradient step on NavirCell's observation and action spaces, env aside; optionally profile it.

    python bench/sac_update.py [--threads 1] [--batch 256] [--net 256,256] [--steps 200] [--profile]

Builds stable-baselines3's SAC (``MultiInputPolicy``) on a stand-in env with ``NavirCell-v0``'s
command-wrapped spaces (:func:`agents.factory.make_env` is not stepped: the update's cost does not
depend on the env), fills its replay buffer with 600 random transitions, then times ``--steps``
gradient steps (``model.train``). Prints JSON: milliseconds per gradient step, and with
``--profile`` the functions that took most of the time (cProfile, by own time).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--net", default="256,256")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--profile", action="store_true")
    args = p.parse_args(argv)

    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC

    from agents.factory import make_env

    torch.set_num_threads(args.threads)
    real = make_env({}, "oracle")
    obs_space, act_space = real.observation_space, real.action_space
    real.close()

    class StandIn(gym.Env):
        observation_space, action_space = obs_space, act_space

        def reset(self, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, False, False, {}

    net = [int(x) for x in args.net.split(",")]
    model = SAC("MultiInputPolicy", StandIn(), batch_size=args.batch, learning_starts=0, buffer_size=5000,
                device="cpu", policy_kwargs={"net_arch": net}, seed=0)
    model.learn(600)
    prof = cProfile.Profile() if args.profile else None
    if prof:
        prof.enable()
    t = time.perf_counter()
    model.train(gradient_steps=args.steps, batch_size=args.batch)
    ms = 1000 * (time.perf_counter() - t) / args.steps
    out: dict = {"bench": "SAC gradient step", "threads": args.threads, "batch": args.batch, "net": net,
                 "steps": args.steps, "ms_per_gradient_step": round(ms, 2), "torch": torch.__version__}
    if prof:
        prof.disable()
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(12)
        out["profile_top"] = s.getvalue().splitlines()[:30]
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
