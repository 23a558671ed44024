"""bench/soak.py: its RSS-growth arithmetic, and a short in-process soak that records RSS and errors."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def soak():
    """The bench script as a module (bench/ is not a package)."""
    spec = importlib.util.spec_from_file_location("soak", ROOT / "bench" / "soak.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_growth_counts_from_the_first_sample_after_warmup(soak):
    samples = [{"episodes": 500, "rss_kb": 100_000}, {"episodes": 1000, "rss_kb": 200_000},
               {"episodes": 1500, "rss_kb": 210_000}]
    g = soak._growth(samples, warmup=1000)
    assert (g["from_episode"], g["to_episode"]) == (1000, 1500)
    assert g["rss_growth_pct"] == 5.0 and g["kb_per_episode"] == 20.0
    assert "note" in soak._growth(samples, warmup=1600)


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="RSS is read from /proc")
def test_short_in_process_soak_records_rss_and_no_errors(soak):
    out = soak.run(4, 1, env_kwargs={"snr_db": -10.0, "noise": "machinery", "speakers": "unseen"}, seed=0,
                   every=2, warmup=2)
    assert out["episodes"] == 4 and out["errors"] == 0
    (proc,) = out["processes"]
    assert [s["episodes"] for s in proc["rss"]] == [2, 4]
    assert all(isinstance(s["rss_kb"], int) and s["rss_kb"] > 0 for s in proc["rss"])
    assert out["episode_wall_s"]["max"] >= out["episode_wall_s"]["p50"] > 0
