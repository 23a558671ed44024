"""bench/streaming.py: it runs, and reports the three figures per width (the figures themselves are the bench's)."""

from __future__ import annotations

from tests.script_helpers import load_script


def test_the_streaming_bench_reports_each_width(capsys):
    bench = load_script("bench/streaming.py", "bench_streaming")
    out = bench.main(["--alphas", "0.125", "--repeats", "1", "--chunk-ms", "200"])
    (row,) = out["rows"]
    assert row["alpha_spec"] == 0.125 and out["chunk_ms"] == 200.0
    assert all(row[k] > 0 for k in ("whole_ms", "finish_ms", "push_ms_max"))
    assert '"bench": "streaming"' in capsys.readouterr().out
