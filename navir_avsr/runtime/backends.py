"""Where a batch of independent jobs runs: worker processes on this machine, or a Ray cluster.

A *backend* runs ``fn(job)`` for every job of a list and yields ``(position, outcome)`` as each
job finishes (completion order), every job exactly once. ``outcome`` is what ``fn`` returned, or a
:class:`JobFailure`: the job raised, or the worker process running it died and it was given up.
The caller writes results as they arrive, so a run cut short keeps everything already finished.

- :class:`LocalBackend` runs ``workers`` processes of this machine (or this process, for one worker);
  they die with this process (:func:`~navir_avsr.runtime.workers.worker_pool`).
- :class:`RayBackend` runs one actor per worker on a Ray cluster (the optional extra ``navir[ray]``).
  With no address it starts a private single-machine cluster that lives as long as the backend
  (and dies with this process on Linux, even by SIGKILL); with ``address`` it joins a running one.

Both call ``initializer(*initargs)`` once in each worker before its first job, and both keep a
worker's process across the jobs (and, for :class:`RayBackend`, across calls of
:meth:`Backend.imap_unordered`), so a worker that caches state in module globals (an env, a
loaded model) builds it once.

A worker that dies (a segfault in native code, ``os._exit``, a lost cluster node) takes the jobs
it held down with it. They are re-run one at a time, each on a worker holding nothing else, which
pins the death on the job that causes it: a local pool (which dies as a whole when one worker
does) re-runs them on fresh single-worker pools and gives up a job that kills that worker too; a
Ray backend replaces the dead actor and gives up a job that killed :data:`MAX_ATTEMPTS` actors
while running alone. A given-up job comes back as ``JobFailure(worker_died=True)``; the other
jobs are unaffected, so one poisonous job costs only itself.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navir_avsr.errors import NavirError

from .workers import worker_pool

__all__ = ["BACKENDS", "MAX_ATTEMPTS", "PIPELINE", "WORKER_ENV", "Backend", "BackendError", "JobFailure",
           "LocalBackend", "RayBackend", "environment", "make_backend"]

#: Backend names, as ``--backend`` takes them.
BACKENDS = ("local", "ray")
#: Deaths of a worker running one job alone before the job is given up (:class:`JobFailure` ``worker_died``).
MAX_ATTEMPTS = 2
#: Jobs a Ray actor holds at once: the next one starts without waiting for the round trip to this process.
PIPELINE = 2
#: What every worker process reads at start-up: one BLAS/OpenMP thread. A job here is one thread's
#: work (MuJoCo, mink's IK, a single-threaded recognizer, a synthesiser); OpenBLAS would otherwise
#: start a thread per core in every worker, and two workers on 2 cores ran no faster than one
#: (200 episodes: 20.7 s against 18.6 s; with one thread each, 11.1 s against 16.8 s, 1.5x).
WORKER_ENV: dict[str, str] = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class BackendError(NavirError, RuntimeError):
    """A backend that cannot start: Ray missing, a cluster that cannot be reached, a worker that fails its set-up."""


@dataclass(frozen=True)
class JobFailure:
    """The outcome of a job that produced no result.

    Attributes:
        error: ``"Type: message"`` of the exception the job raised, or why its worker died.
        worker_died: True when the job was given up because it kills its worker: a Ray actor died
            :data:`MAX_ATTEMPTS` times while running it alone, or its re-run alone on a fresh local pool
            killed that pool's worker too.
        exception: the exception itself where it reached this process (None for a dead worker).
    """

    error: str
    worker_died: bool = False
    exception: BaseException | None = None

    @classmethod
    def of(cls, exc: BaseException) -> JobFailure:
        """The failure of a job that raised ``exc``."""
        return cls(f"{type(exc).__name__}: {exc}", False, exc)


class Backend(ABC):
    """Runs jobs in workers (see the module docstring). A context manager: leaving it calls :meth:`close`."""

    #: The backend's name in :data:`BACKENDS`.
    name: str = ""

    @property
    @abstractmethod
    def workers(self) -> int:
        """How many jobs run at once."""

    @abstractmethod
    def imap_unordered(self, fn: Callable[[Any], Any], jobs: Sequence[Any], *,
                       initializer: Callable[..., Any] | None = None,
                       initargs: tuple = ()) -> Iterator[tuple[int, Any]]:
        """Yield ``(position in jobs, fn(job) or a JobFailure)`` for every job as it finishes.

        ``fn``, the jobs, ``initializer`` and ``initargs`` must be picklable (module-level functions and
        plain data) unless the backend runs them in this process. Closing the iterator early (a
        ``break``, an exception in the caller, SIGTERM's :class:`~navir_avsr.runtime.workers.Terminated`)
        stops the jobs still running.

        Raises:
            BackendError: the workers cannot be started, or their ``initializer`` raised.
        """

    @property
    def runs_here(self) -> bool:
        """True when the jobs run in this process (so state built here, e.g. a cached env, serves them)."""
        return False

    @property
    def shares_files(self) -> bool:
        """True when the workers see this process's files (so a worker may write its output itself)."""
        return False

    def close(self) -> None:
        """Release the workers (and anything the backend started). Idempotent."""

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> dict:
        """What a results file records about where it ran: ``{"backend", "workers", ...}``."""
        return {"backend": self.name, "workers": self.workers}


def _failure_of_dead_worker(exc: BaseException) -> JobFailure:
    return JobFailure(f"worker process died: {type(exc).__name__}: {exc}", True, None)


# -- this machine --------------------------------------------------------------------------
@contextmanager
def environment(env: Mapping[str, str]) -> Iterator[None]:
    """Set the variables ``env`` in this process's environment inside the block; restore them after.

    What workers started inside the block copy (:class:`LocalBackend`), or what a library reads
    meanwhile from ``os.environ``.
    """
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class LocalBackend(Backend):
    """``workers`` processes of this machine; one worker runs the jobs in this process, in order.

    Args:
        workers: processes (>= 1).
        start_method: the ``multiprocessing`` start method of the workers (None: the platform's
            default). ``spawn`` keeps MuJoCo and GL state out of them.
        env: environment variables the workers start with (default :data:`WORKER_ENV`); this process's
            own environment is restored once they have started.
    """

    name = "local"

    def __init__(self, workers: int = 1, *, start_method: str | None = "spawn",
                 env: Mapping[str, str] | None = None) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self._workers = workers
        self.start_method = start_method
        self.env = dict(WORKER_ENV if env is None else env)

    @property
    def workers(self) -> int:
        return self._workers

    @property
    def runs_here(self) -> bool:
        return self._workers == 1

    @property
    def shares_files(self) -> bool:
        return True

    def imap_unordered(self, fn, jobs, *, initializer=None, initargs=()):
        jobs = list(jobs)
        if not jobs:
            return
        if self._workers == 1:
            if initializer is not None:
                initializer(*initargs)
            for i, job in enumerate(jobs):
                try:
                    result = fn(job)
                except Exception as exc:  # noqa: BLE001 - a job fault is the caller's data
                    result = JobFailure.of(exc)
                yield i, result
            return
        ctx = multiprocessing.get_context(self.start_method)
        with environment(self.env):
            yield from self._pooled(fn, jobs, ctx, initializer, initargs)

    def _pooled(self, fn, jobs, ctx, initializer, initargs):
        lost: list[int] = []
        with worker_pool(min(self._workers, len(jobs)), mp_context=ctx, initializer=initializer,
                         initargs=initargs) as pool:
            futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    lost.append(i)  # a worker died: every job in flight failed with it
                    continue
                except Exception as exc:  # noqa: BLE001 - the job raised, or its result did not unpickle
                    result = JobFailure.of(exc)
                yield i, result
        queue = sorted(lost)
        while queue:
            with worker_pool(1, mp_context=ctx, initializer=initializer, initargs=initargs) as pool:
                while queue:
                    i = queue.pop(0)
                    try:
                        result = pool.submit(fn, jobs[i]).result()
                    except BrokenProcessPool as exc:
                        yield i, _failure_of_dead_worker(exc)
                        break  # this pool is gone; the rest go to a fresh one
                    except Exception as exc:  # noqa: BLE001
                        result = JobFailure.of(exc)
                    yield i, result


# -- a Ray cluster -----------------------------------------------------------------------------
def _import_ray():
    try:
        import ray
    except ImportError:
        raise BackendError("the Ray backend needs Ray: pip install 'navir[ray]'") from None
    return ray


class _Worker:
    """The body of one Ray actor: runs the caller's initializer, then jobs, in one long-lived process."""

    def __init__(self, preload: tuple[str, ...] = ()) -> None:
        import importlib

        for name in preload:  # while the caller still prepares its jobs
            importlib.import_module(name)

    def setup(self, initializer, initargs) -> int:
        if initializer is not None:
            initializer(*initargs)
        return os.getpid()

    def run(self, fn, job):
        return fn(job)


#: How long a private cluster may take to start, and the driver to join it, in seconds.
START_TIMEOUT_S = 120.0


_process_token: str | None = None  # see _private_token


def _token_source() -> str | None:
    """Where Ray, in this process's environment, takes its authentication token from (None: nowhere).

    Ray's documented sources, first one set wins: ``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH``, ``~/.ray/auth_token``.
    """
    for name in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):
        if os.environ.get(name):
            return name
    return "~/.ray/auth_token" if (Path.home() / ".ray" / "auth_token").is_file() else None


def _private_token() -> str:
    """The token of the private clusters this process starts when the user has none: one per process.

    Ray's driver keeps the first token it loads until the process ends, so every private cluster this
    process joins must use that same token.
    """
    global _process_token
    if _process_token is None:
        _process_token = secrets.token_hex(32)  # the form of the tokens `ray get-auth-token --generate` makes
    return _process_token


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _die_with_this_process() -> None:
    # Runs in the child between fork and exec: the kernel sends SIGTERM to `ray start --block` when the
    # thread that started it ends, and on SIGTERM it stops every process of the cluster it started.
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


@contextmanager
def _own_signal_handlers() -> Iterator[None]:
    """Keep this process's SIGTERM and SIGINT handlers through ``ray.init``, which replaces them.

    Ray's driver set-up installs a SIGTERM handler that calls ``sys.exit(15)`` and a C handler that
    logs and ends the process; :func:`~navir_avsr.runtime.workers.exit_on_sigterm`'s handler (exit 143
    after the ``finally`` blocks have closed files and stopped the cluster) is what navir's commands
    rely on.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            if handler is not None:
                signal.signal(sig, handler)


def _auth_failure(address: str) -> str:
    """The one-line error of a join that Ray's token authentication (on by default since Ray 2.61) refused."""
    source = _token_source()
    if source is None:
        return (f"cannot join the Ray cluster at {address}: Ray's token authentication is on and this machine has "
                "no token: copy the cluster's token (`ray get-auth-token` on its head node) to ~/.ray/auth_token, "
                "or set RAY_AUTH_TOKEN_PATH to a file holding it; for a cluster started with "
                "RAY_AUTH_MODE=disabled, set RAY_AUTH_MODE=disabled here too")
    path = os.environ.get("RAY_AUTH_TOKEN_PATH", "")
    if source == "RAY_AUTH_TOKEN_PATH" and not os.path.isfile(path):
        return (f"cannot join the Ray cluster at {address}: RAY_AUTH_TOKEN_PATH names no file ({path}): point it "
                "at a file holding the cluster's token, or unset it")
    return (f"cannot join the Ray cluster at {address}: it refused the token from {source}: give {source} the "
            "cluster's token (`ray get-auth-token` on its head node); for a cluster started with "
            "RAY_AUTH_MODE=disabled, set RAY_AUTH_MODE=disabled here too")


class RayBackend(Backend):
    """One Ray actor per worker, each taking one CPU (needs ``pip install 'navir[ray]'``).

    Args:
        address: a running cluster's address (``HOST:PORT``, or ``auto`` for the one ``ray start``
            made on this machine). None: join the Ray of this process when ``ray.init`` was already
            called (e.g. ``ray.init(num_cpus=2)`` in a notebook or a test), else start a private
            single-machine cluster with ``workers`` CPUs, stopped by :meth:`close` (a ``ray start
            --head --block`` child process, which on Linux is also stopped when this process dies).
        workers: actors (default: every CPU of the cluster).
        env: environment variables of the actors (default :data:`WORKER_ENV`).
        preload: modules every actor imports as it starts (e.g. ``("agents.evaluate",)``), so their import
            overlaps the caller's own preparation instead of delaying the first job.

    Every node needs this navir installed (same version) and, for decoded modalities, the models it
    names; clip caches are per node (each node synthesises what it lacks), unless ``NAVIR_CACHE``
    points at a shared folder.

    Each actor holds up to :data:`PIPELINE` jobs, so it starts the next one without waiting for the
    round trip to this process. When an actor dies, the jobs it held are re-run one at a time on an
    actor holding nothing else, which pins the death on the job that causes it.

    Ray's token authentication (on by default since Ray 2.61) stays on. A private cluster uses the
    user's token where Ray finds one (``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH``, ``~/.ray/auth_token``),
    else a random token of this process's, which only the environment of the cluster's processes (and
    of this driver's ``ray.init``) holds: nothing on disk. Ray's driver keeps the token it first loads
    until the process ends, so a process that used such a token cannot start a cluster with a bare
    ``ray.init()`` later (its cluster would find no token): a machine that does both needs a token of
    its own first (``ray get-auth-token --generate``). A cluster joined by ``address`` needs its token
    on this machine; a missing or refused token is a :class:`BackendError` saying what to set.
    """

    name = "ray"

    def __init__(self, address: str | None = None, *, workers: int | None = None,
                 env: Mapping[str, str] | None = None, preload: Sequence[str] = ()) -> None:
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise ValueError(f"workers must be an integer >= 1 or None, got {workers!r}")
        if address is not None and not str(address).strip():
            raise ValueError("address must be HOST:PORT, 'auto' or None")
        self.address = address
        self._requested = workers
        self.env = dict(WORKER_ENV if env is None else env)
        self.preload = tuple(preload)
        self._ray = None
        self._head: subprocess.Popen | None = None
        self._temp_dir: str | None = None
        self._auth_env: dict[str, str] = {}  # what the private cluster and this driver's ray.init read for its token
        self._connected_here = False  # this backend called ray.init (so close() calls ray.shutdown)
        self._joined = False  # it uses the Ray this process had already initialised
        self._starting: threading.Thread | None = None
        self._start_error: BaseException | None = None
        self._connection = None  # the ray module once joined (by the start thread)
        self._actors: list[Any] = []  # set up with self._setup
        self._spare: list[Any] = []  # started, not set up yet
        self._pids: dict[int, int] = {}  # id(actor) -> pid
        self._setup: tuple | None = None  # the (initializer, initargs) the actors have run
        self._actor_class = None  # _Worker as a Ray actor class, made once

    # -- the cluster --
    def start(self, *, wait: bool = True) -> RayBackend:
        """Join or start the cluster and start the actors (the first :meth:`imap_unordered` does it otherwise).

        With ``wait=False`` it returns at once and the joining goes on in a background thread, so a
        caller can prepare its work meanwhile; the next call that needs the cluster waits for it.
        A private cluster's ``ray start`` process is started from the calling thread, which must
        outlive the backend (Linux's parent-death signal follows the thread): the main thread.

        Raises:
            BackendError: Ray is missing, or the cluster cannot be started or joined.
        """
        if self._ray is None and self._starting is None:
            ray = _import_ray()
            if self.address is None and ray.is_initialized():
                self._ray, self._joined = ray, True
                self._spare = [self._new_actor() for _ in range(self._requested or 0)]
                return self
            address = self.address or self._start_private_cluster()
            self._start_error = None
            self._starting = threading.Thread(target=self._join, args=(ray, address), name="navir-ray-start",
                                              daemon=True)
            self._starting.start()
        if wait and self._starting is not None:
            self._starting.join()
            self._starting = None
            if self._start_error is not None:
                self._stop_head()
                error, self._start_error = self._start_error, None
                raise error
            self._ray, self._connected_here = self._connection, True
        return self

    def _join(self, ray, address: str) -> None:
        """The start thread: join the cluster, then start the actors, so they boot while the caller prepares."""
        try:
            from ray.exceptions import AuthenticationError

            deadline = time.monotonic() + START_TIMEOUT_S
            while True:
                try:
                    with environment(self._auth_env):  # read once: the driver keeps the token it loads
                        ray.init(address=address, logging_level="ERROR", log_to_driver=False)
                    break
                except AuthenticationError:  # a missing or refused token: retrying cannot help
                    raise BackendError(_auth_failure(address)) from None
                except (ConnectionError, RuntimeError) as exc:
                    if self._head is None or time.monotonic() > deadline or self._head.poll() is not None:
                        raise BackendError(f"cannot join the Ray cluster at {address}: {exc}") from None
                    time.sleep(0.25)  # the private head is still starting
            self._connection = ray
            n = self._requested or max(1, int(ray.cluster_resources().get("CPU", 1)))
            self._spare = [self._new_actor(ray) for _ in range(n)]
        except BaseException as exc:  # noqa: BLE001 - handed to the thread that waits
            self._start_error = exc if isinstance(exc, BackendError) else BackendError(
                f"cannot join the Ray cluster at {address}: {type(exc).__name__}: {exc}")

    def _start_private_cluster(self) -> str:
        cpus = self._requested or os.cpu_count() or 1
        port = _free_port()
        # Its own temporary folder: `ray start` leaves the address of its cluster in the folder's
        # ray_current_cluster, which a later plain ray.init() of the user's would try to join.
        self._temp_dir = tempfile.mkdtemp(prefix="navir-ray-")
        # `ray start` (unlike a bare ray.init()) refuses to start with token authentication on and no token.
        # Rather than leave one in ~/.ray for good, or in a file that a SIGKILL would leave behind, the
        # cluster gets this process's token in its environment (readable by this user alone, gone with
        # the cluster's processes), and so does this driver's ray.init.
        self._auth_env = {} if _token_source() is not None else {"RAY_AUTH_TOKEN": _private_token()}
        cmd = [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", f"--port={port}",
               f"--num-cpus={cpus}", "--num-gpus=0", "--include-dashboard=false", "--disable-usage-stats",
               f"--temp-dir={self._temp_dir}"]
        self._head = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, preexec_fn=_die_with_this_process,
                                      env={**os.environ, **self._auth_env})
        return f"127.0.0.1:{port}"

    def _stop_head(self) -> None:
        head, self._head = self._head, None
        if head is not None and head.poll() is None:
            head.terminate()  # `ray start --block` stops its cluster on SIGTERM
            try:
                head.wait(30)
            except subprocess.TimeoutExpired:
                head.kill()
                head.wait(5)
        if self._temp_dir is not None:
            shutil.rmtree(self._temp_dir, ignore_errors=True)
            self._temp_dir = None
        self._auth_env = {}

    @property
    def workers(self) -> int:
        if self._requested is not None:
            return self._requested
        self.start()
        return max(1, int(self._ray.cluster_resources().get("CPU", 1)))

    def describe(self) -> dict:
        self.start()
        where = self.address or ("the Ray of this process" if self._joined else "private single-machine cluster")
        return {**super().describe(), "address": where}

    def worker_pids(self) -> list[int]:
        """The process ids of the live, set-up actors (for monitoring, and for tests that kill one)."""
        return [self._pids[id(a)] for a in self._actors if id(a) in self._pids]

    # -- the actors --
    def _new_actor(self, ray=None):
        if self._actor_class is None:
            self._actor_class = (ray or self._ray).remote(num_cpus=1, max_restarts=0, max_task_retries=0,
                                                          runtime_env={"env_vars": self.env})(_Worker)
        return self._actor_class.remote(self.preload)

    def _take_actor(self):
        return self._spare.pop() if self._spare else self._new_actor()

    def _set_up(self, actors: list, initializer, initargs) -> None:
        refs = [a.setup.remote(initializer, initargs) for a in actors]
        for actor, ref in zip(actors, refs):
            try:
                self._pids[id(actor)] = self._ray.get(ref)
            except Exception as exc:  # noqa: BLE001 - a set-up that fails would fail every job
                raise BackendError(f"a Ray worker failed its set-up: {type(exc).__name__}: {exc}") from None

    def _kill(self, actor) -> None:
        self._pids.pop(id(actor), None)
        try:
            self._ray.kill(actor, no_restart=True)
        except Exception:  # noqa: BLE001 - already gone
            pass

    def _ensure_actors(self, n: int, initializer, initargs) -> None:
        if self._setup != (initializer, initargs):  # another kind of job: set every actor up afresh
            for a in self._actors:
                self._kill(a)
            self._actors = []
            self._setup = (initializer, initargs)
        fresh = [self._take_actor() for _ in range(n - len(self._actors))]
        self._set_up(fresh, initializer, initargs)
        self._actors += fresh

    def _replace(self, actor, initializer, initargs):
        self._actors.remove(actor)
        self._kill(actor)
        replacement = self._take_actor()
        self._set_up([replacement], initializer, initargs)
        self._actors.append(replacement)
        return replacement

    def imap_unordered(self, fn, jobs, *, initializer=None, initargs=()):
        jobs = list(jobs)
        if not jobs:
            return
        self.start()
        ray = self._ray
        from ray.exceptions import RayActorError, RayTaskError

        self._ensure_actors(min(self.workers, len(jobs)), initializer, initargs)
        queue = deque(range(len(jobs)))  # jobs not yet run
        suspects: deque[int] = deque()  # jobs that were on an actor when it died: re-run alone
        deaths = [0] * len(jobs)  # deaths of a worker running the job alone
        held: dict[int, set] = {id(a): set() for a in self._actors}  # actor -> refs it holds
        alone: set[int] = set()  # actors running a suspect (they take nothing else)
        running: dict[Any, tuple[Any, int]] = {}  # ObjectRef -> (actor, position)

        def submit(actor, i: int) -> None:
            ref = actor.run.remote(fn, jobs[i])
            running[ref] = (actor, i)
            held[id(actor)].add(ref)

        clean = False
        try:
            while queue or suspects or running:
                for actor in list(self._actors):  # hand out work
                    if id(actor) in alone:
                        continue
                    if suspects and not held[id(actor)]:
                        alone.add(id(actor))
                        submit(actor, suspects.popleft())
                        continue
                    while queue and len(held[id(actor)]) < PIPELINE and not suspects:
                        submit(actor, queue.popleft())
                (ref,), _ = ray.wait(list(running), num_returns=1)
                actor, i = running.pop(ref)
                held[id(actor)].discard(ref)
                try:
                    result = ray.get(ref)
                except RayTaskError as exc:  # the job raised; its actor lives on
                    cause = getattr(exc, "cause", None)
                    result = JobFailure.of(cause) if isinstance(cause, BaseException) else JobFailure(str(exc))
                except RayActorError as exc:  # the actor's process (or node) died under the job
                    was_alone = id(actor) in alone
                    if actor in self._actors:  # its first lost job: replace it, put back what it held
                        others = [running.pop(r)[1] for r in list(held.pop(id(actor))) if r in running]
                        alone.discard(id(actor))
                        replacement = self._replace(actor, initializer, initargs)
                        held[id(replacement)] = set()
                        suspects.extend(others)
                    if was_alone:
                        deaths[i] += 1
                        if deaths[i] >= MAX_ATTEMPTS:
                            yield i, _failure_of_dead_worker(exc)
                            continue
                    suspects.appendleft(i)
                    continue
                alone.discard(id(actor))
                yield i, result
            clean = True
        finally:
            if not clean:  # stopped early: the jobs still running are not waited for
                for a in list(self._actors):
                    self._kill(a)
                self._actors, self._setup = [], None

    def close(self) -> None:
        if self._starting is not None:
            try:
                self.start()
            except BackendError:
                pass
        if self._ray is not None:
            for a in self._actors + self._spare:
                self._kill(a)
            self._actors, self._spare, self._setup = [], [], None
            if self._connected_here:
                self._ray.shutdown()
            self._ray, self._connected_here, self._joined = None, False, False
        self._stop_head()


def make_backend(name: str = "local", *, workers: int | None = None, address: str | None = None,
                 start_method: str | None = "spawn", preload: Sequence[str] = ()) -> Backend:
    """The backend called ``name`` (:data:`BACKENDS`) with ``workers`` workers.

    ``local`` takes ``workers`` (default 1) and ``start_method``; ``ray`` takes ``address``, ``preload``
    and ``workers`` (default: the cluster's CPUs). ``address`` with ``local`` is refused.

    Raises:
        ValueError: an unknown name, a bad count, or an address for the local backend.
        BackendError: ``ray`` without Ray installed.
    """
    if name == "local":
        if address is not None:
            raise ValueError("an address needs the ray backend (--backend ray)")
        return LocalBackend(1 if workers is None else workers, start_method=start_method)
    if name == "ray":
        _import_ray()
        return RayBackend(address, workers=workers, preload=preload)
    raise ValueError(f"unknown backend {name!r}; expected one of {BACKENDS}")
