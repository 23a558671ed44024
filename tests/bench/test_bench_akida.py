"""bench/akida_agreement.py without BrainChip's engine: one line that says how to install it, exit 2, no work."""

from __future__ import annotations

import sys
from pathlib import Path

from tests.script_helpers import load_script

ROOT = Path(__file__).resolve().parents[2]


def test_without_the_engine_it_says_how_to_install_it_in_one_line(monkeypatch, capsys):
    bench = load_script("bench/akida_agreement.py", "akida_agreement_bench")
    monkeypatch.setitem(sys.modules, "akida", None)  # `import akida` raises ImportError, as when not installed

    def no_work(*a, **k):
        raise AssertionError("the bench started without the engine")

    monkeypatch.setattr(bench, "run", no_work)
    assert bench.main(["--count", "1"]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("akida_agreement: error: ") and "navir[akida]" in lines[0]
    assert "Traceback" not in captured.err and not captured.out
