"""Camera frames of NavirCell-v0 and how two of them differ: the before/after pictures of docs/env/.

    python bench/env_frames.py --out docs/env/front_after.png [--seed 0] [--size 480] [--camera front]
    python bench/env_frames.py --compare docs/env/front_before.png docs/env/front_after.png

The frame is ``env.render()`` (``render_mode="rgb_array"``, camera ``front`` by default) right
after ``reset(seed=...)`` and 10 steps of a fixed action, so the arm is mid-move
and every object is in view. ``--compare`` prints the per-pixel difference
(max, mean, share of pixels that differ at all) as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def frame(seed: int = 0, size: int = 480, camera: str = "front") -> np.ndarray:
    """The camera's (size, size, 3) RGB frame of the documented state."""
    from navir_avsr.media.spec import LIP_SHAPE
    from navir_env.env import NavirCellEnv

    env = NavirCellEnv(render_mode="rgb_array", width=size, height=size, camera=camera,
                       clip_source=lambda s, r: (np.zeros(160, np.float32), np.zeros((2,) + LIP_SHAPE, np.uint8)))
    env.reset(seed=seed, options={"command": {"verb": "pick", "object": "green_cube"}})
    for _ in range(10):
        env.step(np.array([0.6, 0.3, -0.5, 0.4, 1.0], np.float32))
    image = env.render()
    env.close()
    return image


def compare(a: np.ndarray, b: np.ndarray) -> dict:
    diff = np.abs(a.astype(np.int16) - b.astype(np.int16))
    return {"max": int(diff.max()), "mean": round(float(diff.mean()), 4),
            "pixels_differing": round(float(np.any(diff > 0, axis=-1).mean()), 5)}


def main(argv: list[str] | None = None) -> int:
    from PIL import Image

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=int, default=480)
    ap.add_argument("--camera", default="front")
    ap.add_argument("--compare", nargs=2, type=Path)
    args = ap.parse_args(argv)
    if args.compare:
        a, b = (np.asarray(Image.open(p).convert("RGB")) for p in args.compare)
        print(json.dumps(compare(a, b)))
        return 0
    if args.out is None:
        ap.error("give --out or --compare")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(frame(args.seed, args.size, args.camera)).save(args.out)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
