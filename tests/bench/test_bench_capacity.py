"""bench/avsr_capacity.py: the run folders it reads, the data it plots and the table it writes."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.script_helpers import load_script

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    module = load_script("bench/avsr_capacity.py", "avsr_capacity")
    return module


def _row(alpha, norm="sliding", clean=0.9, nps=16, ms=20.0):
    return {"run": f"audio_a{alpha}" + ("_band" if norm == "band" else ""), "alpha": alpha, "norm": norm,
            "params": 355000, "unseen_clean": clean, "unseen_m10": clean / 2, "festival_clean": None,
            "nps": {"spec": {"nps": nps, "hw_only": True, "sequences": 1, "device_nps": 78}}, "encoder_ms": ms / 2,
            "encoder_ms_median": ms / 2, "av_decode_ms": ms, "steps": 100, "train_wall_s": 3600.0}


def test_run_folders_name_their_width_and_normalisation(bench):
    assert bench.run_settings(Path("audio_a0.5")) == (0.5, "sliding")
    assert bench.run_settings(Path("audio_a0.25_band")) == (0.25, "band")
    with pytest.raises(ValueError):
        bench.run_settings(Path("audio_clean"))


def test_the_plot_shows_the_sliding_runs_by_width(bench):
    rows = [_row(0.75, clean=0.95, nps=32, ms=50), _row(0.25, clean=0.9), _row(0.25, "band", clean=0.99),
            _row(0.5, clean=0.93, nps=20, ms=30)]
    pts = bench.plot_points(rows)
    assert [p[2] for p in pts["nps"]] == ["alpha 0.25", "alpha 0.5", "alpha 0.75"]  # the band control is apart
    assert pts["nps"] == [(16.0, 90.0, "alpha 0.25"), (20.0, 93.0, "alpha 0.5"), (32.0, 95.0, "alpha 0.75")]
    assert [p[0] for p in pts["ms"]] == [20.0, 30.0, 50.0]


def test_the_table_marks_a_decode_over_budget(bench, tmp_path):
    rows = [_row(0.25), _row(1.0, nps=54, ms=75.0)]
    meta = {"runs": "R", "out": "O", "count": 300, "festival_n": 90, "repeats": 20, "versions": {"navir": "x"},
            "device_nps": 78}
    md = bench.markdown(rows, meta)
    assert "75.0 (over budget)" in md and "20.0 (over budget)" not in md
    assert "| audio_a0.25 | 0.25 | sliding | 355k | 90.0 % | 45.0 % | - | 16 | True |" in md
    bench.plot(rows, tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 1000


def test_only_finished_runs_are_measured(bench, tmp_path):
    import json

    def run(name, events):
        d = tmp_path / name
        d.mkdir()
        (d / "last.pt").write_bytes(b"x")
        (d / "log.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
        return d

    start = {"event": "start", "step": 0, "total_steps": 100}
    assert bench.finished(run("audio_a0.5", [start, {"step": 50}, {"event": "done", "step": 100}]))
    assert not bench.finished(run("audio_a0.75", [start, {"step": 50}]))  # still training (a mid-run last.pt)
    assert not bench.finished(run("audio_a1.0", [start, {"event": "done", "step": 60}]))  # stopped short
