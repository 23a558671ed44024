"""Worker processes die with their parent: SIGKILL or SIGTERM of ``navir eval`` / ``navir corpus build``
leaves no process behind and no torn output; SIGTERM unwinds (exit 143, no traceback)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

if os.name != "posix":
    pytest.skip("POSIX signals (SIGKILL) and process trees", allow_module_level=True)

from tests.process_helpers import CAN_LIST_CHILDREN, ROOT, complete_lines, descendants, start, stop, wait_for  # noqa: E402

pytestmark = pytest.mark.skipif(not CAN_LIST_CHILDREN, reason="needs psutil or /proc to list child processes")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killed_eval_leaves_no_worker_behind(tmp_path, sig):
    out = tmp_path / "eps.jsonl"
    proc = start(["eval", "--modality", "oracle", "--episodes", "300", "--workers", "2", "--verbs", "goto",
                  "--no-progress", "--out", str(out)], tmp_path)
    wait_for(proc, lambda: len(descendants(proc.pid)) >= 2 and out.is_file() and out.read_bytes().count(b"\n") >= 2,
             "two workers and two episodes")
    kids, rc, err = stop(proc, sig)
    assert len(kids) >= 2
    records = complete_lines(out)
    assert 2 <= len(records) < 300 and len({r["index"] for r in records}) == len(records)
    if sig == signal.SIGTERM:
        assert rc == 143, err
        assert "Traceback" not in err and "terminated" in err, err


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killed_corpus_build_leaves_no_worker_behind(tmp_path, sig):
    cache = tmp_path / "own-cache"
    proc = start(["corpus", "build", "--train-speakers", "1", "--unseen-speakers", "1", "--cache", str(cache),
                  "--workers", "2"], tmp_path)

    def clips() -> list[Path]:
        return sorted(cache.glob("corpus/*/clips/[!.]*.npz"))

    wait_for(proc, lambda: len(descendants(proc.pid)) >= 2 and len(clips()) >= 2, "two workers and two clips")
    kids, rc, err = stop(proc, sig)
    assert len(kids) >= 2
    done = clips()
    time.sleep(0.5)
    assert clips() == done, "clips were written after the build was killed"
    assert len(done) < 2 * 183, "the build must be killed mid-way for this test to mean anything"
    for path in done:  # every file that bears a clip's name is complete
        with np.load(path, allow_pickle=False) as z:
            assert z["frames"].ndim == 3 and z["audio"].size > 0
    if sig == signal.SIGTERM:
        assert rc == 143, err
        assert "Traceback" not in err and "terminated" in err, err


def _watched_child(parent_pid: int) -> None:
    from navir_avsr.runtime import workers

    workers._request_parent_death_signal = lambda sig: False  # the portable watchdog alone
    workers.die_with_parent(parent_pid, interval_s=0.1)
    time.sleep(60)


def watched_parent(pid_file: str) -> None:
    """A parent that starts one watched child (spawn), writes its pid to ``pid_file`` and waits to be killed."""
    import multiprocessing

    child = multiprocessing.get_context("spawn").Process(target=_watched_child, args=(os.getpid(),))
    child.start()
    Path(pid_file).write_text(str(child.pid))
    time.sleep(60)


def test_the_watchdog_alone_ends_an_orphaned_worker(tmp_path):
    pid_file = tmp_path / "child.pid"
    parent = subprocess.Popen([sys.executable, "-c", f"from tests.navir_avsr.test_workers import watched_parent; "
                               f"watched_parent({str(pid_file)!r})"], cwd=ROOT)
    wait_for(parent, lambda: pid_file.is_file() and pid_file.read_text(), "the child", timeout=60)
    time.sleep(0.3)  # the child's watchdog is running once its start-up imports are done
    stop(parent, signal.SIGKILL)


def test_a_worker_whose_parent_is_already_gone_exits_at_once():
    import multiprocessing

    from navir_avsr.runtime import workers

    ctx = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    p = ctx.Process(target=workers.die_with_parent, args=(os.getpid() + 1_000_000,))  # not this child's parent
    p.start()
    p.join(10)
    assert p.exitcode == workers.ORPHANED_EXIT


def test_sigterm_raises_terminated_in_the_main_thread():
    from navir_avsr.runtime.workers import SIGTERM_EXIT, Terminated, exit_on_sigterm

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated) as caught:
        with exit_on_sigterm():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # interrupted by the handler
    assert caught.value.code == SIGTERM_EXIT == 143
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.parametrize("method", ["spawn", "fork", "forkserver"])
def test_worker_pool_runs_jobs_under_every_start_method(method):
    """The parent checks must not mistake a fork server (the workers' parent under forkserver) for a death."""
    import multiprocessing

    from navir_avsr.runtime.workers import worker_pool

    if method not in multiprocessing.get_all_start_methods():
        pytest.skip(f"no {method} here")
    with worker_pool(2, mp_context=multiprocessing.get_context(method)) as pool:
        pids = {f.result(timeout=60) for f in [pool.submit(os.getpid) for _ in range(4)]}
    assert pids and os.getpid() not in pids
