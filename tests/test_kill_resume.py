"""Kill a command at a random point, then run it again: nothing is lost, nothing is torn, the end is the same.

For ``navir eval --out``, ``navir eval --sweep``, ``navir corpus build`` and ``navir corpus export``: the
command is stopped by SIGKILL or SIGTERM after a random number of its outputs (drawn from a seeded RNG, so a
failure replays), which must leave no process behind and no partial line in any JSON-lines output. Then it
runs again (``--resume`` for eval; a build resumes by design; an export starts over) and must end with what
one uninterrupted run writes: the same records without their timing fields, byte for byte where the output
is deterministic.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

if os.name != "posix":
    pytest.skip("POSIX signals (SIGKILL) and process trees", allow_module_level=True)

from .process_helpers import CAN_LIST_CHILDREN, complete_lines, start, stop, wait_for  # noqa: E402

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not CAN_LIST_CHILDREN, reason="needs psutil or /proc to list child processes")]

SIGNALS = pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])

#: Fields that differ between two runs of the same work: times, and where the files went.
TIMING = {"wall_s", "env_build_s", "finished_unix", "total_wall_s", "mean_episode_wall_s", "p95_episode_wall_s",
          "max_episode_wall_s", "seconds", "jsonl", "episodes_jsonl", "reused"}


def untimed(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in TIMING}


def by_index(path: Path) -> list[dict]:
    """The untimed episode records of ``path`` in episode order, asserting no line is torn or repeated."""
    records = sorted((untimed(r) for r in complete_lines(path)), key=lambda r: r["index"])
    assert len({r["index"] for r in records}) == len(records), f"an episode is recorded twice in {path}"
    return records


def run_to_end(argv: list[str], tmp_path: Path, name: str) -> str:
    """Run ``navir ARGV`` to its end (exit 0 asserted) and return its stdout."""
    proc = start(argv, tmp_path, name=name)
    try:
        rc = proc.wait(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 0, proc.stderr_path.read_text()[-3000:]
    return proc.stdout_path.read_text()


def kill_after(argv: list[str], tmp_path: Path, sig: int, count, lo: int, hi: int, seed: str) -> int:
    """Start ``navir ARGV``, send ``sig`` once ``count()`` reaches a random number in ``lo..hi``; return that number.

    Asserts the command left no process behind, and with SIGTERM that it exited 143 without a traceback.
    """
    at = random.Random(seed).randint(lo, hi)
    proc = start(argv, tmp_path, name="killed")
    wait_for(proc, lambda: count() >= at, f"{at} outputs")
    _, rc, err = stop(proc, sig)
    if sig == signal.SIGTERM:
        assert rc == 143 and "Traceback" not in err, err
    else:
        assert rc == -signal.SIGKILL
    return at


def lines(*paths: Path) -> int:
    """Complete lines in the files ``paths`` (missing ones count 0)."""
    return sum(p.read_bytes().count(b"\n") for p in paths if p.is_file())


def leftovers(folder: Path) -> list[str]:
    """Temporaries (hidden ``*.tmp`` files) anywhere under ``folder``."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob(".*.tmp"))


# -- navir eval --out F --------------------------------------------------------------
EVAL = ["eval", "--modality", "oracle", "--workers", "2", "--episodes", "24", "--verbs", "goto,pick", "--seed", "3",
        "--json", "--no-progress"]


@pytest.fixture(scope="module")
def eval_baseline(tmp_path_factory):
    d = tmp_path_factory.mktemp("eval-full")
    summary = json.loads(run_to_end([*EVAL, "--out", str(d / "eps.jsonl")], d, "full"))
    return untimed(summary), by_index(d / "eps.jsonl")


@SIGNALS
def test_killed_eval_resumes_to_the_uninterrupted_result(tmp_path, sig, eval_baseline):
    out = tmp_path / "eps.jsonl"
    argv = [*EVAL, "--out", str(out)]
    at = kill_after(argv, tmp_path, sig, lambda: lines(out), 2, 16, f"eval-{sig}")
    kept = complete_lines(out)
    assert at <= len(kept) < 24
    summary = json.loads(run_to_end([*argv, "--resume"], tmp_path, "resumed"))
    assert f"{len(kept)} of 24 episodes kept" in (tmp_path / "resumed.txt").read_text()
    assert (untimed(summary), by_index(out)) == eval_baseline


# -- navir eval --sweep --out-dir D ----------------------------------------------------------
# One worker: the episodes (and the clips they synthesise) run in the command's own process, so SIGTERM
# may land inside espeak's ctypes callback, which must pass it on (navir_avsr.speech.tts).
SWEEP = ["eval", "--sweep", "--modalities", "oracle", "--snr-db", "-10,0", "--episodes", "8", "--verbs", "goto,pick",
         "--seed", "4", "--workers", "1", "--json", "--no-progress"]
SWEEP_FILES = ("sweep.md", "success_vs_snr.png", "versions.json")


def _sweep_state(d: Path) -> dict:
    cells = {p.name: by_index(p) for p in sorted((d / "episodes").glob("*.jsonl"))}
    return {"results": [untimed(r) for r in complete_lines(d / "results.jsonl")], "cells": cells,
            **{name: (d / name).read_bytes() for name in SWEEP_FILES}}


@pytest.fixture(scope="module")
def sweep_baseline(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep-full")
    out = json.loads(run_to_end([*SWEEP, "--out-dir", str(d / "r")], d, "full"))
    return out["cells"], _sweep_state(d / "r")


@SIGNALS
def test_killed_sweep_resumes_to_the_uninterrupted_result(tmp_path, sig, sweep_baseline):
    d = tmp_path / "r"
    argv = [*SWEEP, "--out-dir", str(d)]
    episodes = [d / "episodes" / "oracle_snrm10.jsonl", d / "episodes" / "oracle_snrp0.jsonl"]
    kill_after(argv, tmp_path, sig, lambda: lines(*episodes), 2, 14, f"sweep-{sig}")
    rows = complete_lines(d / "results.jsonl")
    assert len(rows) < 2 and all(r["status"] == "ok" for r in rows)
    for p in episodes:
        if p.is_file():
            complete_lines(p)
    out = json.loads(run_to_end([*argv, "--resume"], tmp_path, "resumed"))
    cells, state = sweep_baseline
    assert out["cells"] == cells and out["errored_cells"] == []
    assert _sweep_state(d) == state
    assert leftovers(d) == []


# -- navir corpus build -------------------------------------------------------------------
BUILD = ["corpus", "build", "--train-speakers", "1", "--unseen-speakers", "1", "--split", "test", "--workers", "2"]


def _clip_files(cache: Path) -> list[Path]:
    return sorted(cache.glob("corpus/*/clips/[!.]*.npz"))


def _clips(cache: Path) -> dict:
    """Every cached clip's arrays, by ``corpus/<name>/clips/<id>.npz`` (the zip's own time stamps aside)."""
    out = {}
    for p in _clip_files(cache):
        with np.load(p, allow_pickle=False) as z:
            out[str(p.relative_to(cache))] = {k: z[k] for k in z.files}
    return out


def _same_clips(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x) for x, y in zip(a.values(), b.values()))


@pytest.fixture(scope="module")
def build_baseline(tmp_path_factory):
    d = tmp_path_factory.mktemp("build-full")
    out = json.loads(run_to_end([*BUILD, "--cache", str(d / "c")], d, "full"))
    assert out["synthesised"] == out["clips"] == 183
    spec = next((d / "c").glob("corpus/*/spec.json"))
    return _clips(d / "c"), spec.read_bytes()


@SIGNALS
def test_killed_corpus_build_completes_on_the_next_run(tmp_path, sig, build_baseline):
    cache = tmp_path / "c"
    argv = [*BUILD, "--cache", str(cache)]
    at = kill_after(argv, tmp_path, sig, lambda: len(_clip_files(cache)), 4, 120, f"build-{sig}")
    done = len(_clip_files(cache))
    assert at <= done < 183
    for p in _clip_files(cache):  # every file bearing a clip's name is complete
        with np.load(p, allow_pickle=False) as z:
            assert z["frames"].ndim == 3 and z["audio"].size > 0
    out = json.loads(run_to_end(argv, tmp_path, "again"))
    assert (out["synthesised"], out["clips"]) == (183 - done, 183)
    clips, spec = build_baseline
    assert _same_clips(_clips(cache), clips)
    assert next(cache.glob("corpus/*/spec.json")).read_bytes() == spec
    assert leftovers(cache) == []  # the killed writers' temporaries went with the second run


# -- navir corpus export --------------------------------------------------------------------
EXPORT = ["corpus", "export", "--train-speakers", "1", "--unseen-speakers", "1", "--count", "24", "--snr-db", "0",
          "--seed", "2"]


def _folder(d: Path) -> dict[str, bytes]:
    """Every file under ``d`` (hidden ones too), by relative path, with its bytes."""
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def export_baseline(tmp_path_factory):
    d = tmp_path_factory.mktemp("export-full")
    run_to_end([*EXPORT, "--cache", str(d / "c"), "--out", str(d / "x")], d, "full")
    return _folder(d / "x"), d / "c"


@SIGNALS
def test_killed_corpus_export_rerun_ends_as_an_uninterrupted_one(tmp_path, sig, export_baseline):
    baseline, _ = export_baseline
    out = tmp_path / "x"
    # An export synthesises missing clips in its own process, so a SIGTERM may land inside espeak's ctypes
    # callback; it must still stop the export (navir_avsr.speech.tts passes it on).
    cache = tmp_path / "c"
    argv = [*EXPORT, "--cache", str(cache), "--out", str(out)]
    partial = out / "manifest.jsonl.partial"  # the manifest's name until the export is complete
    at = kill_after(argv, tmp_path, sig, lambda: lines(partial), 2, 18, f"export-{sig}")
    written = complete_lines(partial)
    assert at <= len(written) < 24 and not (out / "manifest.jsonl").exists()
    for line in written:  # a clip in the manifest is complete: its JSON record lands last
        assert all((out / f).is_file() for f in line["files"].values())
    # What a kill inside a file write leaves (a kill lands there only by chance): the rerun must remove it.
    from navir_avsr.runtime.atomic import host_name

    reaped = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (out / f".{written[0]['id']}.wav.{int(reaped.stdout)}@{host_name()}.7f00ab.tmp").write_bytes(b"RIFF")
    # Rerun as it is (it starts over) or with --resume (it keeps the clips listed): the same folder.
    run_to_end(argv + (["--resume"] if sig == signal.SIGKILL else []), tmp_path, "again")
    assert _folder(out) == baseline


# -- navir demos --out D ----------------------------------------------------------------
DEMOS = ["demos", "--modality", "oracle", "--workers", "2", "--episodes", "16", "--verbs", "goto,pick", "--seed", "6",
         "--no-progress"]


def _dataset_arrays(out: Path) -> list[tuple]:
    import minari

    return [(e.id, e.actions.tobytes(), e.rewards.tobytes(),
             *(e.observations[k].tobytes() for k in sorted(e.observations)))
            for e in minari.MinariDataset(out / "data").iterate_episodes()]


@pytest.fixture(scope="module")
def demos_baseline(tmp_path_factory):
    pytest.importorskip("minari")
    d = tmp_path_factory.mktemp("demos-baseline")
    run_to_end([*DEMOS, "--out", str(d / "base-v0")], d, "baseline")
    return _dataset_arrays(d / "base-v0")


@SIGNALS
def test_killed_navir_demos_leaves_no_dataset_and_resumes_to_the_uninterrupted_one(tmp_path, sig, demos_baseline):
    from agents.demos import partial_dir

    out = tmp_path / "run-v0"
    episodes = partial_dir(out) / "episodes"
    at = kill_after([*DEMOS, "--out", str(out)], tmp_path, sig,
                    lambda: len(list(episodes.glob("[0-9]*.npz"))) if episodes.is_dir() else 0, 2, 10,
                    f"demos-{sig}")
    assert not out.exists(), "a killed run must not leave a dataset at --out"
    assert at <= len(list(episodes.glob("[0-9]*.npz"))) < 16
    summary = json.loads(run_to_end([*DEMOS, "--out", str(out), "--resume"], tmp_path, "resumed"))
    assert summary["kept"] >= at and summary["episodes"] == 16 and not partial_dir(out).exists()
    assert _dataset_arrays(out) == demos_baseline
