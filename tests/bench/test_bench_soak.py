"""bench/soak.py: its RSS-growth arithmetic, and short in-process soaks that record RSS, errors and the clip cache."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.script_helpers import load_script

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def soak():
    """The bench script as a module (bench/ is not a package)."""
    module = load_script("bench/soak.py", "soak")
    return module


def test_growth_counts_from_the_first_sample_after_warmup(soak):
    samples = [{"episodes": 500, "rss_kb": 100_000}, {"episodes": 1000, "rss_kb": 200_000},
               {"episodes": 1500, "rss_kb": 210_000}]
    g = soak._growth(samples, warmup=1000)
    assert (g["from_episode"], g["to_episode"]) == (1000, 1500)
    assert g["rss_growth_pct"] == 5.0 and g["kb_per_episode"] == 20.0
    assert "note" in soak._growth(samples, warmup=1600)


def test_growth_after_the_caches_fill_starts_at_the_first_sample_after_the_fill(soak):
    samples = [{"episodes": e, "rss_kb": kb} for e, kb in ((0, 100_000), (100, 150_000), (200, 151_500))]
    g = soak._after_caches_full({"rss": samples, "clip_cache_full_at": 60})
    assert (g["from_episode"], g["rss_growth_pct"]) == (100, 1.0)
    assert "note" in soak._after_caches_full({"rss": samples, "clip_cache_full_at": None})


needs_proc = pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="RSS is read from /proc")


@needs_proc
def test_short_in_process_soak_records_rss_and_no_errors(soak):
    out = soak.run(4, 1, env_kwargs={"snr_db": -10.0, "noise": "machinery", "speakers": "unseen"}, seed=0,
                   every=2, warmup=2)
    assert out["episodes"] == 4 and out["errors"] == 0
    (proc,) = out["processes"]
    assert [s["episodes"] for s in proc["rss"]] == [0, 2, 4]  # 0: the env built, before the first episode
    assert proc["rss_after_warmup"]["from_episode"] == 2
    assert all(isinstance(s["rss_kb"], int) and 0 < s["rss_kb"] <= s["peak_rss_kb"] for s in proc["rss"])
    assert all(s["clip_cache"]["kb"] <= s["clip_cache"]["max_kb"] for s in proc["rss"])
    assert out["episode_wall_s"]["max"] >= out["episode_wall_s"]["p50"] > 0


@needs_proc
def test_soak_reports_the_episode_its_clip_cache_fills(soak):
    from navir_env.operator import Operator

    # A bound of one byte keeps no clip: the cache is full from the first episode on.
    op = Operator(snr_db=-10.0, memory_bytes=1)
    out = soak.run(3, 1, env_kwargs={"clip_source": op}, seed=0, every=1, warmup=0)
    (proc,) = out["processes"]
    assert proc["caches_full_at"] == 1
    assert proc["rss_after_caches_full"]["from_episode"] == 1
    assert [s["clip_cache"]["evictions"] for s in proc["rss"]] == [0, 1, 2, 3]


@needs_proc
def test_soak_with_warmup_0_prints_its_growth_from_episode_0(soak, capsys):
    assert soak.main(["--episodes", "2", "--workers", "1", "--every", "1", "--warmup", "0"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["warmup"] == 0 and out["modality"] == "oracle"
    (proc,) = out["runs"][0]["processes"]
    assert [s["episodes"] for s in proc["rss"]] == [0, 1, 2]
    assert (proc["rss_after_warmup"]["from_episode"], proc["rss_after_warmup"]["to_episode"]) == (0, 2)
