"""Worker processes die with their parent: SIGKILL or SIGTERM of ``navir eval`` / ``navir corpus build``
leaves no process behind and no torn output; SIGTERM unwinds (exit 143, no traceback)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
# The navir command as the console script runs it; -c, so spawned workers do not re-import a main module.
NAVIR = [sys.executable, "-c", "import sys; from agents.cli import main; sys.exit(main(sys.argv[1:]))"]

if os.name != "posix":
    pytest.skip("POSIX signals (SIGKILL) and process trees", allow_module_level=True)

try:
    import psutil
except ImportError:  # /proc does the same on Linux
    psutil = None

pytestmark = pytest.mark.skipif(psutil is None and not Path("/proc/self/stat").is_file(),
                                reason="needs psutil or /proc to list child processes")


def _stat(pid: int) -> tuple[str, int, str] | None:
    """(state, ppid, start time) of a live process from /proc, None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()  # after "pid (comm)": field 3 (state) onwards
    return fields[0], int(fields[1]), fields[19]


def descendants(pid: int) -> set[tuple[int, str]]:
    """Every process below ``pid``, as (pid, start time) so a reused pid is not mistaken for it."""
    if psutil is not None:
        try:
            kids = psutil.Process(pid).children(recursive=True)
        except psutil.NoSuchProcess:
            return set()
        return {(k.pid, str(k.create_time())) for k in kids}
    table = {}
    for d in os.listdir("/proc"):
        if d.isdigit() and (st := _stat(int(d))) is not None:
            table[int(d)] = st
    out, frontier = set(), [pid]
    while frontier:
        parent = frontier.pop()
        for child, (_, ppid, start) in table.items():
            if ppid == parent and (child, start) not in out:
                out.add((child, start))
                frontier.append(child)
    return out


def alive(proc: tuple[int, str]) -> bool:
    pid, start = proc
    if psutil is not None:
        try:
            p = psutil.Process(pid)
            return str(p.create_time()) == start and p.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False
    st = _stat(pid)
    return st is not None and st[2] == start and st[0] not in "ZX"


def start(argv: list[str], tmp_path: Path) -> subprocess.Popen:
    """Run ``navir ARGV``; its stderr goes to a file (an orphaned worker would hold a pipe open for good)."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "NAVIR_CACHE": str(tmp_path / "cache")}
    with open(tmp_path / "stderr.txt", "wb") as err:
        proc = subprocess.Popen(NAVIR + argv, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=err)
    proc.stderr_path = tmp_path / "stderr.txt"
    return proc


def wait_for(proc: subprocess.Popen, ready, what: str, timeout: float = 90.0) -> None:
    deadline = time.time() + timeout
    while not ready():
        if proc.poll() is not None:
            err = proc.stderr_path.read_text() if getattr(proc, "stderr_path", None) else ""
            pytest.fail(f"the command ended (rc {proc.returncode}) before {what}:\n{err[-2000:]}")
        if time.time() > deadline:
            proc.kill()
            proc.wait()
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.05)


def stop(proc: subprocess.Popen, sig: int) -> tuple[set, int, str]:
    """Send ``sig`` to the command; its processes before the signal, its exit status and its stderr."""
    kids = descendants(proc.pid)
    os.kill(proc.pid, sig)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail("the command did not exit within 30 s of the signal")
    deadline = time.time() + 8.0
    while time.time() < deadline and any(alive(k) for k in kids):
        time.sleep(0.05)
    left = {k for k in kids if alive(k)}
    for pid, _ in left:  # do not leave them to the next test
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    assert not left, f"processes outlived the killed command: {sorted(p for p, _ in left)}"
    err = getattr(proc, "stderr_path", None)
    return kids, proc.returncode, err.read_text() if err is not None else ""


def complete_lines(path: Path) -> list[dict]:
    """The JSON lines of ``path``, asserting none is torn."""
    data = path.read_bytes()
    assert not data or data.endswith(b"\n"), "the last line is torn"
    return [json.loads(line) for line in data.decode().splitlines()]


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
    from navir_avsr.data import workers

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
    parent = subprocess.Popen([sys.executable, "-c", f"from tests.test_workers import watched_parent; "
                               f"watched_parent({str(pid_file)!r})"], cwd=ROOT)
    wait_for(parent, lambda: pid_file.is_file() and pid_file.read_text(), "the child", timeout=60)
    time.sleep(0.3)  # the child's watchdog is running once its start-up imports are done
    stop(parent, signal.SIGKILL)


def test_a_worker_whose_parent_is_already_gone_exits_at_once():
    import multiprocessing

    from navir_avsr.data import workers

    ctx = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    p = ctx.Process(target=workers.die_with_parent, args=(os.getpid() + 1_000_000,))  # not this child's parent
    p.start()
    p.join(10)
    assert p.exitcode == workers.ORPHANED_EXIT


def test_sigterm_raises_terminated_in_the_main_thread():
    from navir_avsr.data.workers import SIGTERM_EXIT, Terminated, exit_on_sigterm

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

    from navir_avsr.data.workers import worker_pool

    if method not in multiprocessing.get_all_start_methods():
        pytest.skip(f"no {method} here")
    with worker_pool(2, mp_context=multiprocessing.get_context(method)) as pool:
        pids = {f.result(timeout=60) for f in [pool.submit(os.getpid) for _ in range(4)]}
    assert pids and os.getpid() not in pids
