"""A plain (non-editable) install must carry every package, the MJCF assets and shipped models."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]


def _declared_packages() -> set[str]:
    return set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])


def test_every_python_package_is_declared():
    found = set()
    for top in ("navir_avsr", "navir_env", "agents"):
        for init in (ROOT / top).rglob("__init__.py"):
            if "__pycache__" not in init.parts:
                found.add(".".join(init.parent.relative_to(ROOT).parts))
    missing = found - _declared_packages()
    assert not missing, f"add these to [tool.setuptools] packages in pyproject.toml: {sorted(missing)}"


@pytest.mark.slow
def test_wheel_carries_assets_and_models(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation", "-q", "-w",
         str(tmp_path)],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("navir-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in ROOT.joinpath("assets").rglob("*"):
        if path.is_file() and "__pycache__" not in path.parts:
            assert "navir_assets/" + str(path.relative_to(ROOT / "assets")) in names, path
    for path in ROOT.joinpath("navir_avsr", "models").glob("*"):
        if path.is_file():
            assert f"navir_avsr/models/{path.name}" in names, path
    for path in ROOT.joinpath("agents", "policies").glob("*"):
        if path.is_file():
            assert f"agents/policies/{path.name}" in names, path
    assert "agents/cli/__init__.py" in names and "navir_avsr/lang/grammar.py" in names
