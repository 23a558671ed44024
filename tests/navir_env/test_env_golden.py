"""NavirCell-v0 still does what it did: trajectories for fixed seeds and actions against tests/data/env_golden.npz.

The golden file was recorded by ``bench/env_golden.py`` before the issue-16 speed-ups
(IK, observation and task bookkeeping rewritten for speed); every observation, reward,
flag and info string must come out the same. The comparison runs where MuJoCo, NumPy, mink
and daqp are the versions the file was recorded with, and is skipped (saying why) elsewhere.

Flags, info strings and the command clip's hash must match exactly. The float fields
(``robot``, ``objects``, ``reward``) match within :data:`FLOAT_ATOL`: with the same versions
another CPU gave differences of up to 3e-8 (its BLAS and libm pick other kernels and
summation orders), while a change of behaviour moves a trajectory by far more (one control
step of the arm is 2 cm; a contact that goes differently, millimetres).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.script_helpers import load_script

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "data" / "env_golden.npz"
#: Largest difference allowed in the float fields (metres, radians, reward units): 30x the 3e-8 seen across CPUs.
FLOAT_ATOL = 1e-6
FLOAT_FIELDS = ("robot", "objects", "reward")


@pytest.fixture(scope="module")
def golden_bench():
    """bench/env_golden.py as a module (bench/ is not a package)."""
    module = load_script("bench/env_golden.py", "env_golden")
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


def _changed(a: np.ndarray, b: np.ndarray, field: str) -> np.ndarray:
    """Per element: whether ``b`` differs from the recorded ``a`` (beyond :data:`FLOAT_ATOL` for float fields)."""
    if field in FLOAT_FIELDS:
        return np.abs(a.astype(np.float64) - b.astype(np.float64)) > FLOAT_ATOL
    return a != b


@pytest.mark.parametrize("field", ["robot", "objects", "reward", "flags", "text", "command_sha256"])
def test_trajectories_match_the_golden_file(recorded, field):
    stored, now = recorded
    episodes = sorted({k.split("/")[0] for k in now})
    differ = []
    for name in episodes:
        key = f"{name}/{field}"
        a, b = stored[key], now[key]
        if a.shape != b.shape:
            differ.append(f"{name} (shape {a.shape} -> {b.shape})")
            continue
        changed = np.atleast_1d(_changed(a, b, field))
        changed = changed.reshape(len(changed), -1).any(axis=1)
        if changed.any():
            differ.append(f"{name} (first at record {int(np.argmax(changed))})")
    assert not differ, f"{field} changed in: {', '.join(differ)}"


def test_the_tolerance_catches_a_changed_step():
    """A trajectory moved by 1e-5 (far less than any change of behaviour) already fails the comparison."""
    a = np.zeros((4, 3))
    assert not _changed(a, a + 3e-8, "robot").any()
    assert _changed(a, a + np.array([0, 1e-5, 0])[None], "robot").any()
    assert _changed(np.array(["a"]), np.array(["b"]), "text").all()


def test_scripted_episodes_succeed(recorded):
    stored, _ = recorded
    for key in stored.files:
        if key.startswith("scripted_") and key.endswith("/flags"):
            terminated, _, success, _ = stored[key][-1]
            assert terminated and success, key
