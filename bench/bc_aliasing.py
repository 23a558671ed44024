"""Where the scripted expert acts on state its observation does not show (why cloning it can fail).

    python bench/bc_aliasing.py [--verb pick] [--episodes 24] [--seed 100]

Runs the scripted expert on ``oracle`` episodes of one verb, no noise, and for every step keeps
the policy's observation vector (:func:`agents.policy_io.policy_vector`), the expert's action,
its phase, and how far the controller's target (``TARGET_POS``, ``TARGET_YAW`` of
:mod:`navir_env.obs`) is from the measured TCP (position in metres, yaw in radians). Then, for
the 20 % of steps whose nearest other step (in the standardised observation) is closest, it
compares the two steps' expert actions: a large difference between near-identical observations
is an action the observation cannot determine, or a decision threshold between them.
``--hide-targets`` drops the controller's targets and the objects' turns from the vectors first,
which is what a policy saw before they were in the observation. ``--expert reactive`` measures
:class:`agents.reactive.ReactiveExpert`, whose actions are a function of the observation by
construction (what disagreement remains is its thresholds). Prints JSON: the gaps' percentiles,
the disagreement overall, per action dimension and per phase.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _yaw(quat_wxyz: np.ndarray) -> float:
    w, x, y, z = (float(v) for v in quat_wxyz)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--verb", default="pick")
    p.add_argument("--episodes", type=int, default=24)
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--expert", default="scripted", choices=("scripted", "reactive"),
                   help="the generator-based ScriptedExpert, or ReactiveExpert (its feedback-law twin)")
    p.add_argument("--hide-targets", action="store_true",
                   help="compare observations without the controller's targets and the objects' turns")
    args = p.parse_args(argv)

    from scipy.spatial import cKDTree

    from agents.evaluate import POLICIES, episode_commands
    from agents.factory import make_env
    from agents.policy_io import policy_vector
    from navir_env.obs import GRIPPER_TARGET, OBJECTS_SHAPE, ROBOT_SIZE, TARGET_POS, TARGET_YAW, TCP_POS, TCP_QUAT, TURN
    env = make_env({"snr_db": None}, "oracle")
    commands = episode_commands((args.verb,))
    xs, acts, gaps, phases, wins = [], [], [], [], 0
    for i in range(args.episodes):
        expert = POLICIES[args.expert]()
        expert.reset()
        obs, _ = env.reset(seed=args.seed + i, options={"command": commands[i % len(commands)]})
        done = False
        while not done:
            action = expert.act(obs)
            robot = obs["robot"]
            dyaw = (float(robot[TARGET_YAW]) - _yaw(robot[TCP_QUAT]) + math.pi) % (2 * math.pi) - math.pi
            xs.append(policy_vector(obs))
            acts.append(action)
            gaps.append((float(np.linalg.norm(robot[TARGET_POS] - robot[TCP_POS])), abs(dyaw)))
            phases.append(expert.phase)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        wins += bool(info.get("is_success")) and bool(terminated)
    env.close()

    x, a, g, ph = np.array(xs), np.array(acts), np.array(gaps), np.array(phases)
    if args.hide_targets:
        hidden = [*range(TARGET_POS.start, TARGET_POS.stop), TARGET_YAW, GRIPPER_TARGET]
        hidden += [ROBOT_SIZE + row * OBJECTS_SHAPE[1] + TURN for row in range(OBJECTS_SHAPE[0])]
        x = np.delete(x, hidden, axis=1)
    z = (x - x.mean(0)) / (x.std(0) + 1e-6)
    dist, idx = cKDTree(z).query(z, k=2)
    close = dist[:, 1] <= np.percentile(dist[:, 1], 20)
    diff = np.abs(a - a[idx[:, 1]])
    norm = np.linalg.norm(a - a[idx[:, 1]], axis=1)

    def pct(v):
        return {f"p{q}": round(float(np.percentile(v, q)), 4) for q in (50, 90, 100)}

    out = {"bench": "scripted expert: hidden state behind its actions", "verb": args.verb,
           "expert": args.expert, "targets_and_turns_in_the_compared_observation": not args.hide_targets,
           "episodes": args.episodes, "expert_successes": wins, "steps": len(x),
           "target_minus_tcp_m": pct(g[:, 0]), "target_minus_tcp_yaw_rad": pct(g[:, 1]),
           "phases": dict(Counter(phases).most_common()),
           "nearest_pair_action_disagreement": {"l2": pct(norm[close]),
                                                "p90_per_action_dim": np.round(np.percentile(diff[close], 90, 0),
                                                                               3).tolist()},
           "p90_l2_disagreement_per_phase": {p: round(float(np.percentile(norm[close & (ph == p)], 90)), 3)
                                             for p in sorted(set(phases)) if (close & (ph == p)).sum() >= 20}}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
