"""Worker pools whose processes never outlive the process that started them, and a SIGTERM that unwinds.

A worker blocked on its pool's job queue never learns that its parent died (it holds the queue's
other end itself), so a killed ``navir eval`` or ``navir corpus build`` used to leave its workers
and the resource tracker asleep for good. :func:`worker_pool` starts every worker with
:func:`die_with_parent`, two independent guards:

- **parent-death signal** (Linux): the worker asks the kernel for SIGKILL when its parent dies
  (``prctl(PR_SET_PDEATHSIG)``), then checks that its parent is still the process that started the
  pool: a parent that died before the request was made would never send the signal;
- **watchdog** (everywhere): a daemon thread exits the worker (status :data:`ORPHANED_EXIT`) when the
  parent is gone, seen as the ``multiprocessing`` parent sentinel turning ready (the end of a pipe
  the parent holds open, or the parent's handle on Windows) or ``os.getppid()`` changing, polled
  every :data:`WATCH_INTERVAL_S` seconds.

Once the workers are gone, the resource tracker reads end-of-file and exits by itself.

An exception leaving the ``with worker_pool(...)`` block (:class:`Terminated`, ``KeyboardInterrupt``,
any error) stops the pool at once (:func:`stop_pool`): pending jobs are cancelled, running ones are
not waited for, the workers are terminated.

:func:`exit_on_sigterm` turns SIGTERM into :class:`Terminated` in the main thread, so ``finally``
blocks run (output files are flushed and closed, pools stopped) and the process exits with
:data:`SIGTERM_EXIT` (143, as a shell reports a process killed by SIGTERM).
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any

__all__ = ["ORPHANED_EXIT", "SIGTERM_EXIT", "WATCH_INTERVAL_S", "Terminated", "die_with_parent", "exit_on_sigterm",
           "stop_pool", "worker_pool", "trim_heap"]

#: Exit status of a worker that found its parent gone.
ORPHANED_EXIT = 1
#: Exit status after SIGTERM under :func:`exit_on_sigterm`: 128 + SIGTERM.
SIGTERM_EXIT = 128 + 15
#: How often the watchdog thread looks at its parent, in seconds.
WATCH_INTERVAL_S = 0.5

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


class Terminated(SystemExit):
    """SIGTERM, raised in the main thread under :func:`exit_on_sigterm`; ``code`` is :data:`SIGTERM_EXIT`.

    A :class:`SystemExit`, so ``except Exception`` (an episode fault recorded as data) never swallows it
    and an uncaught one ends the interpreter without a traceback.
    """

    def __init__(self) -> None:
        super().__init__(SIGTERM_EXIT)


@contextmanager
def exit_on_sigterm() -> Iterator[None]:
    """While active, SIGTERM raises :class:`Terminated` in the main thread; the old handler is restored after.

    Only the first SIGTERM raises; later ones are ignored while the program unwinds (the unwinding is
    bounded: :func:`stop_pool` kills what does not stop within its grace). Outside the main thread
    (where no handler can be set) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired = False

    def on_sigterm(signum, frame) -> None:
        nonlocal fired
        if not fired:
            fired = True
            raise Terminated()

    old = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _request_parent_death_signal(sig: int) -> bool:
    """Ask Linux to send ``sig`` to this process when its parent dies; False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):  # no libc symbols (static or exotic builds): the watchdog still runs
        return False


def _parent_sentinel(parent_pid: int):
    """The ``multiprocessing`` parent sentinel of this process when ``parent_pid`` is that parent, else None."""
    parent = multiprocessing.parent_process()
    return parent.sentinel if parent is not None and parent.pid == parent_pid else None


def _ready(sentinel, timeout: float) -> bool:
    try:
        return bool(multiprocessing.connection.wait([sentinel], timeout=timeout))
    except OSError:  # a broken sentinel says nothing; the other guards remain
        return False


def _watch(parent_pid: int, sentinel, watch_ppid: bool, interval_s: float) -> None:
    while True:
        if sentinel is not None:
            gone = _ready(sentinel, interval_s)
        else:
            time.sleep(interval_s)
            gone = False
        if gone or (watch_ppid and os.getppid() != parent_pid):
            os._exit(ORPHANED_EXIT)


def die_with_parent(parent_pid: int, *, interval_s: float = WATCH_INTERVAL_S) -> None:
    """Make this process exit when ``parent_pid``, the process that started it, dies (see the module docstring).

    Call it first thing in a worker, with the pid of the process that started it (taken in that
    process, before the start). Exits at once (status :data:`ORPHANED_EXIT`) when that process is
    already gone. A worker made by a fork server (``forkserver``, Python 3.14's default on Linux) has
    the server as its parent: the signal then comes when the server dies (it exits with the process
    it serves) and the watchdog watches the starter through the sentinel alone.

    Linux ties the parent-death signal to the *thread* that started the worker: start pools from a
    thread that outlives them (the main thread, as every navir command does).
    """
    # The signal is asked for before the checks: a parent that died before the request made no
    # signal and never will, and the checks below catch exactly that case.
    _request_parent_death_signal(signal.SIGKILL)
    sentinel = _parent_sentinel(parent_pid)
    # Another parent means reparented (the starter is gone) or a fork server; only the sentinel tells which.
    watch_ppid = os.getppid() == parent_pid
    if (sentinel is not None and _ready(sentinel, 0.0)) or (sentinel is None and not watch_ppid):
        os._exit(ORPHANED_EXIT)
    threading.Thread(target=_watch, args=(parent_pid, sentinel, watch_ppid, interval_s), name="navir-parent-watch",
                     daemon=True).start()


class _WorkerStart:
    """A pool's initializer (picklable for spawn): :func:`die_with_parent`, then the caller's own initializer."""

    def __init__(self, parent_pid: int, initializer: Callable[..., Any] | None, initargs: tuple) -> None:
        self.parent_pid, self.initializer, self.initargs = parent_pid, initializer, initargs

    def __call__(self) -> None:
        # A forked worker inherits the parent's Python handlers (exit_on_sigterm's): stop_pool's terminate
        # must simply end it.
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        die_with_parent(self.parent_pid)
        if self.initializer is not None:
            self.initializer(*self.initargs)


def stop_pool(pool: ProcessPoolExecutor, *, grace_s: float = 2.0) -> None:
    """Stop ``pool`` now: cancel its pending jobs, do not wait for running ones, terminate its workers.

    Workers get SIGTERM, then SIGKILL when still alive ``grace_s`` seconds later; returns once they are gone.
    """
    # ProcessPoolExecutor has no public list of its workers; CPython keeps them in _processes.
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + grace_s
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(1.0)


@contextmanager
def worker_pool(max_workers: int, *, mp_context=None, initializer: Callable[..., Any] | None = None,
                initargs: tuple = ()) -> Iterator[ProcessPoolExecutor]:
    """A :class:`~concurrent.futures.ProcessPoolExecutor` whose workers die with this process.

    Arguments as the executor's (``initializer`` and ``initargs`` must be picklable under spawn).
    Every worker runs :func:`die_with_parent` before ``initializer``. Leaving the block normally waits
    for the jobs, as the executor's own ``with`` does; leaving it by an exception calls :func:`stop_pool`.
    """
    pool = ProcessPoolExecutor(max_workers, mp_context=mp_context,
                               initializer=_WorkerStart(os.getpid(), initializer, initargs))
    try:
        yield pool
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown(wait=True)


_LIBC: Any = None


def trim_heap() -> bool:
    """Give the C heap's free pages back to the OS (glibc's ``malloc_trim(0)``); False where there is no glibc.

    A long evaluation loads and evicts clips of varying size and makes fresh noise arrays every
    episode; glibc keeps the freed holes inside its heap, so RSS crept by about 5-11 KB per
    episode although the memory in use stayed flat (measured with ``bench/soak.py``: flat with a
    trim every 50 episodes). Cheap (well under a millisecond on a few hundred MB).
    """
    global _LIBC
    if _LIBC is None:
        import ctypes
        import ctypes.util

        try:
            lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            lib.malloc_trim.argtypes = [ctypes.c_size_t]
            lib.malloc_trim.restype = ctypes.c_int
            _LIBC = lib
        except (OSError, AttributeError):
            _LIBC = False
    if not _LIBC:
        return False
    _LIBC.malloc_trim(0)
    return True
