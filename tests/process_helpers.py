"""Running ``navir`` as a child process and watching its process tree: shared by the kill and concurrency tests.

POSIX only (signals, /proc or psutil); test modules that use these skip elsewhere.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# The navir command as the console script runs it; -c, so spawned workers do not re-import a main module.
NAVIR = [sys.executable, "-c", "import sys; from agents.cli import main; sys.exit(main(sys.argv[1:]))"]

try:
    import psutil
except ImportError:  # /proc does the same on Linux
    psutil = None

#: Whether this machine can list a process's children (psutil, or Linux's /proc).
CAN_LIST_CHILDREN = psutil is not None or Path("/proc/self/stat").is_file()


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
    """Whether the process ``(pid, start time)`` of :func:`descendants` still runs (a zombie does not)."""
    pid, start = proc
    if psutil is not None:
        try:
            p = psutil.Process(pid)
            return str(p.create_time()) == start and p.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False
    st = _stat(pid)
    return st is not None and st[2] == start and st[0] not in "ZX"


def start(argv: list[str], tmp_path: Path, *, name: str = "stderr", env: dict[str, str] | None = None
          ) -> subprocess.Popen:
    """Run ``navir ARGV`` with ``NAVIR_CACHE`` under ``tmp_path`` (or as ``env`` sets it).

    Its stderr goes to ``tmp_path/<name>.txt`` and its stdout to ``tmp_path/<name>.out`` (files: an orphaned
    worker would hold a pipe open for good), as ``proc.stderr_path`` and ``proc.stdout_path``; ``name`` tells
    apart commands that run side by side.
    """
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "NAVIR_CACHE": str(tmp_path / "cache"),
           **(env or {})}
    err_path, out_path = tmp_path / f"{name}.txt", tmp_path / f"{name}.out"
    with open(err_path, "wb") as err, open(out_path, "wb") as out:
        proc = subprocess.Popen(NAVIR + argv, cwd=ROOT, env=env, stdout=out, stderr=err)
    proc.stderr_path, proc.stdout_path = err_path, out_path
    return proc


def wait_for(proc: subprocess.Popen, ready, what: str, timeout: float = 90.0) -> None:
    """Poll ``ready()`` until true; fail the test when ``proc`` ends first or ``timeout`` s pass."""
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
    """Send ``sig`` to the command; its processes before the signal, its exit status and its stderr.

    Fails the test when the command outlives the signal by 30 s or any of its processes by 8 s more
    (those are killed, so they do not disturb the next test).
    """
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
