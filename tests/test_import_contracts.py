"""The import-linter contracts of pyproject.toml hold, and break when a layer imports one above it."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = shutil.which("lint-imports")
pytestmark = pytest.mark.skipif(LINT is None, reason="import-linter is not installed (.ci/run installs it)")


def _copy(tmp: Path) -> Path:
    for pkg in ("navir_avsr", "navir_env", "agents"):
        shutil.copytree(ROOT / pkg, tmp / pkg, ignore=shutil.ignore_patterns("*.pt", "*.json", "__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp / "pyproject.toml")
    return tmp


def _lint(tree: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run([LINT, "--no-cache"], cwd=tree, env=env, capture_output=True, text=True, timeout=300)


def test_the_ground_floor_importing_a_layer_above_breaks_the_contract(tmp_path):
    tree = _copy(tmp_path)
    ok = _lint(tree)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    cache = tree / "navir_avsr" / "runtime" / "cache.py"
    cache.write_text(cache.read_text() + "\nfrom navir_avsr.data import corpus  # noqa: E402,F401\n")
    broken = _lint(tree)
    assert broken.returncode != 0
    assert "BROKEN" in broken.stdout and "navir_avsr.runtime.cache -> navir_avsr.data.corpus" in broken.stdout



def test_agents_reaching_into_the_cells_internals_breaks_the_contract(tmp_path):
    tree = _copy(tmp_path)
    seeds = tree / "agents" / "seeds.py"
    seeds.write_text(seeds.read_text() + "\nfrom navir_env.robot import REACH  # noqa: E402,F401\n")
    broken = _lint(tree)
    assert broken.returncode != 0
    assert "navir_env.api, not its internals BROKEN" in broken.stdout
    assert "agents.seeds -> navir_env.robot" in broken.stdout
