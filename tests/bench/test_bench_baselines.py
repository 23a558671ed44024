"""bench/baselines.py's report: the table and the plotted numbers come from the run folders' logs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.script_helpers import load_script

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    module = load_script("bench/baselines.py", "baselines")
    return module


def _log(folder: Path, rows: list[dict], torn: bool = False) -> None:
    folder.mkdir(parents=True)
    text = "".join(json.dumps(r) + "\n" for r in rows)
    (folder / "log.jsonl").write_text(text + ('{"event": "eval", "timeste' if torn else ""), encoding="utf-8")


def test_report_reads_every_run_and_plots_what_it_tabulates(bench, tmp_path):
    runs = tmp_path / "runs"
    _log(runs / "rl" / "sac_goto_s0", [{"event": "start"}, {"event": "eval", "timesteps": 5000, "success_rate": 0.1},
                                      {"event": "eval", "timesteps": 10000, "success_rate": 0.4}], torn=True)
    _log(runs / "rl" / "sac_goto_s1", [{"event": "eval", "timesteps": 10000, "success_rate": 0.6},
                                      {"event": "eval", "timesteps": 5000, "success_rate": 0.2}])
    _log(runs / "rl" / "ppo_pick_s2", [{"event": "progress", "timesteps": 100}])  # no evaluation yet: left out
    _log(runs / "bc" / "rotate_n100_s0", [{"event": "eval", "success_rate": 0.75}])
    _log(runs / "bc" / "rotate_n25_s0", [{"event": "eval", "success_rate": 0.25}])
    data = bench.report(runs, tmp_path / "out")
    assert data["rl"] == {"sac": {"goto": [(0, [(5000, 0.1), (10000, 0.4)]), (1, [(5000, 0.2), (10000, 0.6)])]}}
    assert data["bc"] == {"rotate": [(25, 0, 0.25), (100, 0, 0.75)]}
    md = (tmp_path / "out" / "results.md").read_text()
    assert "| SAC | goto | 2 | 10000 | 0.40, 0.60 | 0.50 |" in md and "| rotate (seed 0) | 100 | 0.75 |" in md
    assert json.loads((tmp_path / "out" / "curves.json").read_text())["bc"]["rotate"] == [[25, 0, 0.25],
                                                                                           [100, 0, 0.75]]
    assert (tmp_path / "out" / "curves.png").stat().st_size > 1000
