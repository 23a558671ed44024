"""Offscreen rendering with a backend that works here: EGL first, then OSMesa.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is imported. When
the variable is set we respect it; when it is not, :func:`make_renderer`
tries EGL and then OSMesa by handing the classic renderer the matching
context class, and reports which one it used.
"""

from __future__ import annotations

import os

import mujoco

__all__ = ["make_renderer"]

_BACKENDS = ("egl", "osmesa")


def _context_class(backend: str):
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:  # pragma: no cover
        raise ValueError(backend)
    return GLContext


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> tuple[mujoco.Renderer, str]:
    """An offscreen ``mujoco.Renderer`` and the name of the GL backend it runs on.

    Raises:
        RuntimeError: if no backend can create a context (the errors of each are listed).
    """
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        return mujoco.Renderer(model, height, width), chosen
    from mujoco.rendering.classic import gl_context  # the module the classic Renderer reads

    errors = []
    for backend in _BACKENDS:
        try:
            gl_context.GLContext = _context_class(backend)
            return mujoco.Renderer(model, height, width), backend
        except Exception as err:  # noqa: BLE001 - any failure means: try the next backend
            errors.append(f"{backend}: {err}")
    raise RuntimeError("no offscreen OpenGL backend works (" + "; ".join(errors) + ")")
