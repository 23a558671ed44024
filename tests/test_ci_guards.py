"""The CI guard against cross-module private imports (.ci/private_imports.py) flags what it promises."""

from pathlib import Path

from .script_helpers import load_script

ROOT = Path(__file__).resolve().parents[1]


def _guard():
    mod = load_script(".ci/private_imports.py", "private_imports")
    return mod


def _write(root: Path, rel: str, text: str) -> Path:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def test_flags_private_names_modules_and_env_reach_ins(tmp_path):
    g = _guard()
    _write(tmp_path, "agents/__init__.py", "")
    _write(tmp_path, "agents/helpers.py", "def _hidden():\n    pass\n\n\ndef shown():\n    pass\n")
    _write(tmp_path, "agents/_impl.py", "")
    bad = _write(tmp_path, "agents/user.py", (
        "from agents.helpers import _hidden, shown\n"
        "from .helpers import _hidden as h\n"
        "import agents._impl\n"
        "from agents import helpers\n"
        "helpers._hidden()\n"
        "def f(env):\n"
        "    return env.unwrapped._state\n"))
    found = g.findings(bad, tmp_path)
    assert len(found) == 5, found
    assert any("agents.helpers._hidden" in f and ":1:" in f for f in found)
    assert any(":2:" in f for f in found)
    assert any("private module agents._impl" in f for f in found)
    assert any("uses helpers._hidden" in f for f in found)
    assert any(".unwrapped._state" in f for f in found)


def test_allows_public_names_dunders_and_own_privates(tmp_path):
    g = _guard()
    _write(tmp_path, "navir_env/__init__.py", "__version__ = '1'\n")
    ok = _write(tmp_path, "navir_env/user.py", (
        "from navir_env import __version__\n"
        "def _mine():\n    pass\n"
        "_mine()\n"
        "def f(env):\n"
        "    return env.unwrapped.dt\n"))
    assert g.findings(ok, tmp_path) == []
    assert g.main([str(tmp_path)]) == 0
