"""A picture of the cell (``navir snapshot --out out.png [--camera front] [--seed 0]`` writes one).

Used for the README picture; shadows are on here (slow on a CPU, fine for one frame).
"""

from __future__ import annotations

import mujoco
import numpy as np

from .rendering import make_renderer
from .robot import Arm
from .scene import Cell, build_model, sample_layout

__all__ = ["snapshot"]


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

