"""Offscreen rendering with a backend that works here: EGL first, then OSMesa.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` once, when it is imported:
without the variable it picks GLFW, which needs a display and aborts the
process (not an exception) on a headless machine. A program, or a test suite,
that sets ``MUJOCO_GL`` after something imported mujoco would still get GLFW.
So :func:`make_renderer` hands the classic renderer the context class itself,
every time, whatever mujoco chose at import: the backend ``MUJOCO_GL`` names
now when it is ``egl`` or ``osmesa``, else (unset) EGL and then OSMesa, the
first that makes a context. Any other value (``glfw``, ``glx``) is mujoco's own
choice and is left to it. It reports which backend it used.

:class:`Renderers` keeps one such renderer per image size for a model, made on
first use; ``NavirCellEnv`` renders through it (``render()`` and
``render_camera()``). Each renderer's offscreen buffer is exactly its image size:
the multisampled buffer is cleared and resolved whole every frame, and on a
software rasteriser a buffer larger than the image (the model's 1280 x 1280) costs
time for pixels nobody reads. The image is the same, pixel for pixel.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from .errors import EnvValueError, RenderError

__all__ = ["OFFSCREEN_BACKENDS", "make_renderer", "Renderers"]

#: Headless backends :func:`make_renderer` selects itself, tried in this order when ``MUJOCO_GL`` is unset.
OFFSCREEN_BACKENDS = ("egl", "osmesa")


def _context_class(backend: str):
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:  # pragma: no cover
        raise EnvValueError(backend)
    return GLContext


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> tuple[mujoco.Renderer, str]:
    """An offscreen ``mujoco.Renderer`` and the name of the GL backend it runs on.

    The backend is chosen as the module docstring says, independent of whether
    ``MUJOCO_GL`` was set before or after mujoco was imported.

    Raises:
        RuntimeError: if no backend can create a context (the errors of each are listed).
    """
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen and chosen not in OFFSCREEN_BACKENDS:
        return mujoco.Renderer(model, height, width), chosen
    from mujoco.rendering.classic import gl_context  # the module the classic Renderer reads

    errors = []
    for backend in (chosen,) if chosen else OFFSCREEN_BACKENDS:
        try:
            gl_context.GLContext = _context_class(backend)
            return mujoco.Renderer(model, height, width), backend
        except Exception as err:  # noqa: BLE001 - any failure means: try the next backend
            errors.append(f"{backend}: {err}")
    raise RenderError("no offscreen OpenGL backend works (" + "; ".join(errors) + ")")


class Renderers:
    """Offscreen renderers of one model, one per (height, width), made on first use by :func:`make_renderer`.

    Args:
        model: the model to draw. Each renderer gets an offscreen buffer of its own image
            size (``vis.global_.offwidth`` / ``offheight`` are set to it while the renderer
            is made, then put back), whatever the model asks for.

    Attributes:
        backend: the GL backend of the last renderer made (None before the first).
    """

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.backend: str | None = None
        self._by_size: dict[tuple[int, int], mujoco.Renderer] = {}

    def render(self, data: mujoco.MjData, camera: str, width: int, height: int) -> np.ndarray:
        """The (height, width, 3) uint8 RGB image of the state in ``data`` seen from ``camera``.

        Raises:
            RuntimeError: if no backend can create a context (see :func:`make_renderer`).
        """
        key = (int(height), int(width))
        renderer = self._by_size.get(key)
        if renderer is None:
            vis = self.model.vis.global_
            asked = vis.offwidth, vis.offheight
            vis.offwidth, vis.offheight = key[1], key[0]  # read once, when the renderer's buffers are made
            try:
                renderer, self.backend = make_renderer(self.model, *key)
            finally:
                vis.offwidth, vis.offheight = asked
            self._by_size[key] = renderer
        renderer.update_scene(data, camera=camera)
        return renderer.render()

    def close(self) -> None:
        """Free every GL context; a later :meth:`render` makes new ones."""
        for renderer in self._by_size.values():
            renderer.close()
        self._by_size.clear()
