"""bench/sparsity.py's report: which model it chooses, and that the figure plots the table's numbers."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.script_helpers import load_script

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    module = load_script("bench/sparsity.py", "sparsity_bench")
    return module


def _row(label, rate, acc):
    energy = {"name": label, "params": 1e6, "macs_per_window": 8e7, "windows": 25, "gflops_per_sentence": 4.0,
              "e_ann_mj": 7.0, "firing_rate": rate, "e_snn_uj": 1800 * rate, "ratio": 7.0 / (1.8 * rate)}
    return {"label": label, "model": label, "command_accuracy_m10": acc, "wer_m10": 1 - acc, "n_eval": 1464,
            "firing_rate_clean": rate, "firing_rate_m10": rate + 0.01, "energy": energy}


def test_the_sparsest_model_within_the_accuracy_target_is_chosen(bench):
    rows = [_row("av", 0.40, 0.965), _row("a", 0.30, 0.964), _row("b", 0.18, 0.9625), _row("c", 0.10, 0.95)]
    assert bench.choose(rows)["label"] == "b"  # c is sparser but 1.5 points worse
    assert bench.choose([rows[0], rows[3]]) is None
    md = bench.markdown(rows, None, "b")
    assert "| b | 18.00 | 19.00 | 2.22x | 96.25 | -0.25 |" in md
    assert "Chosen (sparsest within 0.3 points of av at -10 dB): b" in md


def test_the_figure_plots_each_row_and_the_targets(bench):
    rows = [_row("av", 0.40, 0.965), _row("lambda 30", 0.25, 0.96)]
    ax = bench.sparsity_figure(rows).axes[0]
    points = [tuple(line.get_xydata()[0]) for line in ax.lines if line.get_label() in ("av", "lambda 30")]
    assert points == [pytest.approx((40.0, 96.5)), pytest.approx((25.0, 96.0))]
    targets = {line.get_label(): line for line in ax.lines if line.get_label().startswith("target")}
    assert targets["target: -0.3 points"].get_ydata()[0] == pytest.approx(96.2)
    assert targets["target: half the rate"].get_xdata()[0] == pytest.approx(20.0)


def test_run_folders_name_their_settings(bench):
    assert bench.run_settings(Path("runs/sparse_8")) == (8.0, 0.0)
    assert bench.run_settings(Path("sparse_20_t1e-2")) == (20.0, 0.01)
    assert bench.run_label(Path("sparse_8_t3e-3")) == "lambda 8, threshold lr 0.003"
    with pytest.raises(ValueError, match="not a run folder"):
        bench.run_settings(Path("sparse_x"))
