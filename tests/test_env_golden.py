"""NavirCell-v0 still does what it did: trajectories for fixed seeds and actions against tests/data/env_golden.npz.

The golden file was recorded by ``bench/env_golden.py`` before the issue-16 speed-ups
(IK, observation and task bookkeeping rewritten for speed); every observation, reward,
flag and info string must come out bit for bit the same. Bit equality holds for one
floating-point stack, so the comparison runs where MuJoCo, NumPy, mink and daqp are the
versions the file was recorded with, and is skipped (saying why) elsewhere.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "env_golden.npz"


@pytest.fixture(scope="module")
def golden_bench():
    """bench/env_golden.py as a module (bench/ is not a package)."""
    spec = importlib.util.spec_from_file_location("env_golden", ROOT / "bench" / "env_golden.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def recorded(golden_bench):
    stored = np.load(GOLDEN)
    meta = {k.split("/", 1)[1]: str(stored[k]) for k in stored.files if k.startswith("meta/")}
    here = golden_bench.versions()
    if meta != here:
        pytest.skip(f"golden file recorded with {meta}, this stack is {here}: bit equality is not defined across them")
    return stored, golden_bench.record()


def test_every_golden_episode_is_recorded_again(recorded):
    stored, now = recorded
    assert sorted(now) == sorted(k for k in stored.files if not k.startswith("meta/"))


@pytest.mark.parametrize("field", ["robot", "objects", "reward", "flags", "text", "command_sha256"])
def test_trajectories_are_bit_identical(recorded, field):
    stored, now = recorded
    episodes = sorted({k.split("/")[0] for k in now})
    differ = []
    for name in episodes:
        key = f"{name}/{field}"
        a, b = stored[key], now[key]
        if a.shape != b.shape or not np.array_equal(a, b):
            first = "shape" if a.shape != b.shape else int(np.argwhere(np.atleast_1d(a != b).reshape(len(a), -1)
                                                                        .any(axis=1))[0, 0])
            differ.append(f"{name} (first at record {first})")
    assert not differ, f"{field} changed in: {', '.join(differ)}"


def test_scripted_episodes_succeed(recorded):
    stored, _ = recorded
    for key in stored.files:
        if key.startswith("scripted_") and key.endswith("/flags"):
            terminated, _, success, _ = stored[key][-1]
            assert terminated and success, key
