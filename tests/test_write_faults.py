"""Outputs that cannot be written: one line and exit 2, no torn line, and a state a rerun continues.

``navir eval --out``, ``eval --sweep --out-dir``, ``corpus export --out`` and ``demos --out``, each
on a disk that fills up and in a read-only folder.

A disk that fills up is a file-size limit here (``RLIMIT_FSIZE`` in the child, SIGXFSZ ignored): a
write past it is cut short, and the next fails with EFBIG, as a full disk's does with ENOSPC. Each
test first runs the command without a limit, which fills the child's cache (so the limited run
writes nothing but its outputs) and gives the output of an uninterrupted run to compare with. A
read-only folder is ``os.open`` and the other writing calls raising EROFS for paths in it, in this
process: a chmod'ed folder does not stop root.
"""

from __future__ import annotations

import builtins
import errno
import io
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from .process_helpers import NAVIR, ROOT

resource = pytest.importorskip("resource")
pytestmark = pytest.mark.slow

EVAL = ["eval", "--modality", "oracle", "--episodes", "8", "--verbs", "goto", "--seed", "3", "--no-progress",
        "--json"]
# A small corpus of its own, so that the export does not synthesise the default one.
CORPUS = ["--train-speakers", "3", "--unseen-speakers", "2", "--corpus-seed", "3"]
DEMOS = ["demos", "--episodes", "4", "--modality", "oracle", "--verbs", "goto,pick", "--seed", "5", "--no-progress"]
# Fields of an episode record that differ from run to run (timings).
TIMINGS = {"wall_s", "finished_unix", "env_build_s"}


def navir(argv: list[str], tmp_path: Path, limit: int | None = None) -> subprocess.CompletedProcess:
    """``navir ARGV`` in a child with its own cache, its files limited to ``limit`` bytes each (None: no limit)."""
    def preexec() -> None:
        import signal

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG), not the process
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "NAVIR_CACHE": str(tmp_path / "cache")}
    # Pipes, not files: the limit would cut a stderr file too.
    return subprocess.run(NAVIR + argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
                          preexec_fn=None if limit is None else preexec)


def one_error_line(done: subprocess.CompletedProcess, *needles: str) -> str:
    """The command's error, asserting exit 2 and one ``navir: error: cannot write ...`` line with ``needles``
    ending stderr (after the progress bar of a command that has one), no traceback."""
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and "Error:" not in done.stderr, done.stderr
    *before, err = done.stderr.strip().splitlines()
    assert not any(line.startswith("navir") for line in before), done.stderr
    assert err.startswith("navir: error: cannot write "), err
    for needle in needles:
        assert needle in err, err
    return err


def whole_lines(path: Path) -> list[dict]:
    data = path.read_bytes()
    assert data.endswith(b"\n") or not data, f"{path} ends in a torn line"
    return [json.loads(line) for line in data.splitlines()]


def untimed(records: list[dict]) -> list[dict]:
    return sorted(({k: v for k, v in r.items() if k not in TIMINGS} for r in records), key=lambda r: r["index"])


# -- a disk that fills up ----------------------------------------------------------------
def test_eval_out_on_a_full_disk_keeps_whole_lines_and_resumes_to_the_uninterrupted_run(tmp_path):
    ref = tmp_path / "ref.jsonl"
    assert navir(EVAL + ["--out", str(ref)], tmp_path).returncode == 0
    out = tmp_path / "e.jsonl"
    # ~820 bytes a line: three lines fit, the fourth is cut short by the limit, then cut off again.
    one_error_line(navir(EVAL + ["--out", str(out)], tmp_path, limit=3000), str(out), "File too large",
                   "resume")
    kept = whole_lines(out)
    assert 0 < len(kept) < 8 and out.stat().st_size < 3000
    done = navir(EVAL + ["--out", str(out), "--resume"], tmp_path)
    assert done.returncode == 0, done.stderr
    assert untimed(whole_lines(out)) == untimed(whole_lines(ref))
    assert json.loads(done.stdout)["success_rate"] == 1.0


def test_a_sweep_on_a_full_disk_stops_with_whole_files_and_resumes(tmp_path):
    sweep = ["eval", "--sweep", "--modalities", "oracle", "--snr-db", "-10,0", "--episodes", "8", "--verbs", "goto",
             "--seed", "3", "--no-progress", "--json"]
    assert navir(sweep + ["--out-dir", str(tmp_path / "ref")], tmp_path).returncode == 0
    out = tmp_path / "results"
    one_error_line(navir(sweep + ["--out-dir", str(out)], tmp_path, limit=3000), "File too large",
                   f"kept in {out}", "resume")
    assert whole_lines(out / "results.jsonl") == []  # the first cell was cut: no row, not an error row
    cut = whole_lines(out / "episodes" / "oracle_snrm10.jsonl")
    assert 0 < len(cut) < 8
    done = navir(sweep + ["--out-dir", str(out), "--resume"], tmp_path)
    assert done.returncode == 0, done.stderr
    for cell in ("oracle_snrm10", "oracle_snrp0"):
        assert untimed(whole_lines(out / "episodes" / f"{cell}.jsonl")) == \
            untimed(whole_lines(tmp_path / "ref" / "episodes" / f"{cell}.jsonl"))
    assert [c["status"] for c in json.loads(done.stdout)["cells"]] == ["ok", "ok"]


def test_an_export_on_a_full_disk_is_visibly_incomplete_and_resumes_to_the_same_files(tmp_path):
    export = ["corpus", "export", *CORPUS, "--cache", str(tmp_path / "ccache"), "--count", "3", "--snr-db", "-10"]
    ref = tmp_path / "ref"
    assert navir(export + ["--out", str(ref)], tmp_path).returncode == 0
    out = tmp_path / "export"
    # The clips' WAVs are 27 to 69 kB and the contact sheet 265 kB: the export stops at a clip or at the sheet.
    one_error_line(navir(export + ["--out", str(out)], tmp_path, limit=50_000), "File too large", "resume")
    assert not (out / "manifest.jsonl").exists()  # no manifest: not a complete export
    kept = whole_lines(out / "manifest.jsonl.partial")
    for line in kept:  # what the partial manifest lists is complete
        for name in line["files"].values():
            assert (out / name).read_bytes() == (ref / name).read_bytes()
    done = navir(export + ["--out", str(out), "--resume"], tmp_path)
    assert done.returncode == 0, done.stderr
    assert (out / "manifest.jsonl").read_bytes() == (ref / "manifest.jsonl").read_bytes()
    assert not (out / "manifest.jsonl.partial").exists()
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in ref.iterdir())
    for p in ref.iterdir():
        assert (out / p.name).read_bytes() == p.read_bytes(), p.name


def test_demos_on_a_full_disk_keep_their_episodes_and_resume_to_the_same_dataset(tmp_path):
    pytest.importorskip("minari")
    import minari

    ref = tmp_path / "ref-v0"
    assert navir(DEMOS + ["--out", str(ref)], tmp_path).returncode == 0
    out = tmp_path / "d-v0"
    # The episode files are 8 to 20 kB, the HDF5 file of four over 100 kB: h5py's write fails (and would
    # kill the process it runs in).
    one_error_line(navir(DEMOS + ["--out", str(out)], tmp_path, limit=100_000), f"cannot write {out}:",
                   "File too large", f"kept in {out}.partial", "resume")
    assert not out.exists()
    assert len(list((tmp_path / "d-v0.partial" / "episodes").glob("*.npz"))) == 4
    done = navir(DEMOS + ["--out", str(out), "--resume"], tmp_path)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["kept"] == 4 and not (tmp_path / "d-v0.partial").exists()
    a, b = (list(minari.MinariDataset(d / "data").iterate_episodes()) for d in (out, ref))
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.actions, y.actions)
        for key in x.observations:
            assert np.array_equal(x.observations[key], y.observations[key])


# -- a read-only folder ------------------------------------------------------------------
@pytest.fixture
def read_only(monkeypatch, tmp_path):
    """A folder ``tmp_path/ro`` whose contents cannot be created, replaced or removed (EROFS), in this process."""
    ro = tmp_path / "ro"
    ro.mkdir()
    root = str(ro)

    def inside(path) -> bool:
        try:
            p = os.path.abspath(os.fspath(path))
        except TypeError:  # a file descriptor
            return False
        return p == root or p.startswith(root + os.sep)

    def refuse(path):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fspath(path))

    def guard(real, *, paths=1, writes=None):
        def call(*args, **kwargs):
            if any(inside(a) for a in args[:paths]) and (writes is None or writes(*args, **kwargs)):
                refuse(args[0])
            return real(*args, **kwargs)
        return call

    def writing_mode(file, mode="r", *args, **kwargs):
        return any(c in mode for c in "wax+")

    def writing_flags(path, flags, *args, **kwargs):
        return bool(flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND))

    monkeypatch.setattr(os, "open", guard(os.open, writes=writing_flags))
    for name in ("mkdir", "unlink", "remove", "rmdir"):
        monkeypatch.setattr(os, name, guard(getattr(os, name)))
    for name in ("replace", "rename"):
        monkeypatch.setattr(os, name, guard(getattr(os, name), paths=2))
    opener = guard(builtins.open, writes=writing_mode)
    monkeypatch.setattr(builtins, "open", opener)
    monkeypatch.setattr(io, "open", opener)
    monkeypatch.setenv("NAVIR_CACHE", str(tmp_path / "cache"))
    return ro


@pytest.mark.parametrize("argv, out", [
    (EVAL + ["--out", "{ro}/e.jsonl"], "{ro}/e.jsonl"),
    (["eval", "--sweep", "--modalities", "oracle", "--snr-db", "-10,0", "--episodes", "2", "--no-progress",
      "--out-dir", "{ro}/results"], "{ro}/results/episodes"),
    (["corpus", "export", *CORPUS, "--cache", "{tmp}/ccache", "--count", "2", "--out", "{ro}/export"],
     "{ro}/export"),
    (DEMOS + ["--out", "{ro}/d-v0"], "{ro}/d-v0.partial/episodes"),
], ids=["eval", "sweep", "export", "demos"])
def test_a_read_only_folder_is_one_line_and_exit_2_before_any_work(read_only, tmp_path, capsys, monkeypatch, argv,
                                                                   out):
    from agents import evaluate as ev
    from agents.cli import main

    if argv[0] == "demos":
        pytest.importorskip("minari")

    def no_episode(*args, **kwargs):
        raise AssertionError("an episode ran, though nothing can be written")

    monkeypatch.setattr(ev, "run_episode", no_episode)
    fill = {"ro": str(read_only), "tmp": str(tmp_path)}
    assert main([a.format(**fill) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"navir: error: cannot write {out.format(**fill)}: Read-only file system", err
    assert not list(read_only.iterdir())
