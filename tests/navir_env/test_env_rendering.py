"""Offscreen rendering picks a headless GL backend itself, whatever mujoco chose when it was imported.

mujoco reads ``MUJOCO_GL`` once, at import; unset, it takes GLFW, which aborts the process (SIGABRT,
not an exception) on a machine without a display. These run in fresh processes with no ``MUJOCO_GL``
and no ``DISPLAY``, the shell of a new user, because an abort would take the test runner down with it.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

RENDER = """
import os, sys
import mujoco  # imported first, with MUJOCO_GL unset: mujoco picks GLFW
{before}
from navir_env.env import NavirCellEnv
env = NavirCellEnv(render_mode="rgb_array", width=64, height=48, camera="front")
env.reset(seed=0)
img = env.render()
assert img.shape == (48, 64, 3) and img.std() > 5, img.std()
print(env.render_backend)
"""


def _run(before: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    return subprocess.run([sys.executable, "-c", RENDER.format(before=before)], env=env, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("before", ["", "os.environ['MUJOCO_GL'] = 'egl'", "os.environ['MUJOCO_GL'] = 'osmesa'"],
                         ids=["unset", "egl-after-import", "osmesa-after-import"])
def test_renders_headless_whatever_mujoco_chose_at_import(before):
    done = _run(before)
    if "osmesa" in before and "osmesa:" in done.stderr and "OSMesa" in done.stderr:
        pytest.skip("OSMesa is not installed here")
    assert done.returncode == 0, done.stderr[-2000:]
    backend = done.stdout.strip().splitlines()[-1]
    assert backend in ("egl", "osmesa")
    if before:
        assert backend == before.split("'")[-2]  # the backend the variable names, not GLFW
