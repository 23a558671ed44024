"""Render a picture of the cell: ``python -m navir_env.snapshot out.png [--camera front] [--seed 0]``.

Used for the README picture; shadows are on here (slow on a CPU, fine for one frame).
"""

from __future__ import annotations

import argparse

import mujoco
import numpy as np

from .rendering import make_renderer
from .robot import Arm
from .scene import CAMERAS, Cell, build_model, sample_layout


def snapshot(camera: str = "front", seed: int = 0, pose: str = "ready", width: int = 960,
             height: int = 720, shadows: bool = True) -> tuple[np.ndarray, str]:
    """An RGB image (H, W, 3) of a seeded layout with the arm at a named pose, and the GL backend used."""
    model = build_model(shadows=shadows)
    data = mujoco.MjData(model)
    Arm(model).set_pose(data, pose)
    Cell(model).apply_layout(data, sample_layout(np.random.default_rng(seed)))
    renderer, backend = make_renderer(model, height, width)
    renderer.update_scene(data, camera=camera)
    image = renderer.render()
    renderer.close()
    return image, backend


def main() -> None:
    ap = argparse.ArgumentParser(description="Render the NAVIR cell to a PNG.")
    ap.add_argument("out")
    ap.add_argument("--camera", default="front", choices=CAMERAS)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pose", default="ready")
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--height", type=int, default=720)
    args = ap.parse_args()
    import cv2

    image, backend = snapshot(args.camera, args.seed, args.pose, args.width, args.height)
    cv2.imwrite(args.out, cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out} ({args.width}x{args.height}, camera {args.camera}, GL backend {backend})")


if __name__ == "__main__":
    main()
