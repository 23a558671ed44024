"""Atomic file writes: a reader finds the old file or the complete new one under a name, never a partial one.

A file is written under a hidden temporary name in the target's own folder,
``.<name>.<pid>@<host>.<token>.tmp`` (no real suffix, so globs for finished
files such as ``*.npz`` never match it, and the final rename stays on one file
system), and renamed onto the target with :func:`os.replace` once complete.
``<host>`` is this machine's name with every character outside
``[A-Za-z0-9-]`` replaced by ``-`` (:func:`host_name`), so that writers on
several hosts sharing a folder (a cache on NFS) tell their temporaries apart
even when their PIDs coincide.

A killed writer leaves its temporary behind. :func:`remove_stale_temporaries`
deletes such leftovers only when their writer is provably gone
(:func:`is_stale_temporary`), so a clean-up never breaks another process's
write in progress: a temporary of this host is judged by its PID, one of
another host (whose PIDs cannot be probed from here) by its age alone. Names
of earlier versions, ``.<name>.<pid>.<token>.tmp`` and ``.<name>.<pid>.tmp``
(written on this host), are still judged by their PID.

JSON-lines outputs are appended with :class:`JsonlAppender`: each line is
encoded once and handed to the kernel in a single ``write`` on an ``O_APPEND``
descriptor, so a kill of the writer leaves the file ending with a whole line
(the rare exceptions the kernel allows are in its docstring); a line the disk
has no room for is cut back off, so a full disk never leaves part of one.

A write that fails (a full disk, a file-size limit, a read-only folder) raises
:class:`~navir_avsr.errors.WriteError`, an :class:`OSError` naming the target
whose message is one line; :func:`writing` gives other writes (``mkdir``, a
library's own file) the same error.
"""

from __future__ import annotations

import errno
import json
import os
import re
import socket
import stat
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from navir_avsr.errors import WriteError

__all__ = ["AtomicFile", "atomic_write", "JsonlAppender", "WriteError", "writing", "STALE_TEMPORARY_AGE_S",
           "host_name", "temporary_owner", "temporary_host", "is_stale_temporary", "remove_stale_temporaries"]

#: Age (seconds since the last write) past which a temporary whose name carries no PID counts as stale.
#: Generous: no writer of this project keeps one temporary open for that long.
STALE_TEMPORARY_AGE_S: float = 3600.0

#: Longest host part of a temporary's name: a long FQDN must not push names past the 255-byte limit.
_HOST_CHARS = 64

# ``.<name>.<pid>@<host>.<token>.tmp`` (AtomicFile), tried first. The "@" keeps the forms apart: with a
# plain ``.<host>.`` field, ``.a.npz.123.7f.tmp`` of the earlier form would read as host "npz". Then
# ``.<name>.<pid>.<token>.tmp`` (earlier AtomicFile), before ``.<name>.<pid>.tmp`` (earlier still): a
# token may be all digits and would pass for that form's PID.
_HOSTED_TMP = re.compile(r"^\..+\.(?P<pid>\d+)@(?P<host>[A-Za-z0-9-]+)\.[0-9a-f]+\.tmp$")
_OWNED_TMP = (_HOSTED_TMP, re.compile(r"^\..+\.(?P<pid>\d+)\.[0-9a-f]+\.tmp$"),
              re.compile(r"^\..+\.(?P<pid>\d+)\.tmp$"))


def host_name() -> str:
    """This host's name as temporaries carry it: :func:`socket.gethostname` with every character outside
    ``[A-Za-z0-9-]`` replaced by ``-``, cut to 64 characters (``"localhost"`` for an empty name).

    Two hosts whose names differ only in the replaced characters (``a.b`` and ``a-b``) look alike; a
    shared folder needs host names that stay distinct after this replacement.
    """
    name = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:_HOST_CHARS]
    return name or "localhost"


@contextmanager
def writing(path: str | os.PathLike, hint: str = "") -> Iterator[None]:
    """Turn an :class:`OSError` raised in the block into a :class:`~navir_avsr.errors.WriteError` naming ``path``.

    For the writes of an output that do not go through this module (creating its folder, a
    library writing its own file format); a ``WriteError`` raised in the block passes unchanged.
    ``hint`` (what is left and how to continue) is set on the error when it has none.
    """
    try:
        yield
    except OSError as exc:
        err = WriteError.of(exc, path)
        if hint and not err.hint:
            err.hint = hint
        if err is exc:
            raise
        raise err from exc


class AtomicFile:
    """A temporary path beside ``path`` that :meth:`commit` renames onto ``path`` and :meth:`discard` deletes.

    For writers that stream into a file over many calls (e.g. an MP4 encoder):
    write to :attr:`tmp`, then call exactly one of :meth:`commit` or
    :meth:`discard` (the second call of either is a no-op). As a context manager
    it commits on a clean exit and discards on an exception. The temporary name
    is unique per object, so two writers of the same target never share it.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}@{host_name()}.{id(self):x}.tmp")
        self.done = False

    def commit(self) -> Path:
        """Rename the temporary file onto :attr:`path` (atomic) and return :attr:`path`."""
        if not self.done:
            os.replace(self.tmp, self.path)
            self.done = True
        return self.path

    def discard(self) -> None:
        """Delete the temporary file, if any; :attr:`path` is left as it was."""
        self.done = True
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> AtomicFile:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            if exc_type is None:
                self.commit()
        finally:
            if self.tmp.exists():  # an exception, or a failed rename: leave nothing behind
                self.tmp.unlink()
        return False


class JsonlAppender:
    """Appends JSON lines to ``path`` so that a kill of the writer, even SIGKILL, leaves no partial line.

    Each :meth:`append` encodes its object once (``json.dumps(obj, default=str)`` and a newline,
    UTF-8) and hands the whole line to the kernel in a single :func:`os.write` on an ``O_APPEND``
    descriptor: no signal handler or exception can run between two parts of a line, so the line
    is in the file whole or not at all, and lines of processes appending to one file on a local
    file system never interleave. Only a short write makes it write the rest in a second call:
    a regular file gives one when the disk fills up or a file-size limit (``ulimit -f``) is
    reached, and the next call then fails; the part of the line already written is then cut
    off again (:func:`os.ftruncate` to where the line began) before the error is raised, so the
    file ends with the lines before it, whole. (Lines another process appended to the same file
    between the two calls are cut with it: it is writing to the same full disk.) The other short
    write is Linux's when a SIGKILL lands while a line that crosses a 4 KiB page boundary of the
    file is being copied in: the process is gone before it can cut anything, and readers drop a
    last line without its newline. No buffering: a line is in the file (the page cache) when
    :meth:`append` returns, and on disk too with ``fsync=True`` (a failed ``fsync`` cuts the line
    off too: the kernel may have dropped its pages).

    Opened without ``truncate`` on a file whose last line a killed writer tore (no final
    newline), the first line appended is preceded by a newline: the fragment stays a line of its
    own, which JSON readers skip, and the new lines stay whole. The parent folder must exist.

    Use as a context manager, or call :meth:`close` (a second call is a no-op); :meth:`append`
    after :meth:`close` raises :class:`ValueError`.

    Args:
        path: the JSON-lines file (created when missing).
        truncate: empty the file first; otherwise append after its lines.
        fsync: :func:`os.fsync` after every line (durable across a power loss, slower).

    Raises:
        WriteError: the file cannot be opened for writing (e.g. a read-only folder).
    """

    def __init__(self, path: str | os.PathLike, *, truncate: bool = False, fsync: bool = False):
        self.path = Path(path)
        self.fsync = fsync
        flags = os.O_WRONLY | os.O_APPEND | os.O_CREAT | (os.O_TRUNC if truncate else 0)
        self._fd: int | None = None
        with writing(self.path):
            self._fd = os.open(self.path, flags | getattr(os, "O_CLOEXEC", 0), 0o666)
        self._prefix = b"" if truncate else _torn_tail_prefix(self.path)

    @property
    def closed(self) -> bool:
        return self._fd is None

    def append(self, obj: Any) -> None:
        """Write ``obj`` as one JSON line (see the class docstring).

        Raises:
            ValueError: the appender is closed.
            TypeError, ValueError: ``obj`` cannot be encoded (nothing is written).
            WriteError: the write failed (e.g. the disk is full); nothing of the line is left in the file.
        """
        if self._fd is None:
            raise ValueError(f"append to a closed JsonlAppender of {self.path}")
        data = self._prefix + (json.dumps(obj, default=str) + "\n").encode("utf-8")
        view = memoryview(data)
        start = None  # where this line began, once a part of it is in the file and may have to be cut off
        try:
            while view:
                n = os.write(self._fd, view)
                if n <= 0:  # no progress and no error: what a full disk does to some file systems
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                if start is None and (n < len(view) or self.fsync):
                    start = _line_start(self._fd, n)
                view = view[n:]
            if self.fsync:
                os.fsync(self._fd)
        except OSError as exc:
            if start is not None and not _cut(self._fd, start):
                self._prefix = b"\n"  # the fragment stays: the next line must not be glued to it
            raise WriteError.of(exc, self.path) from exc
        self._prefix = b""  # it went out with this line

    def close(self) -> None:
        """Close the file; a second call is a no-op.

        Raises:
            WriteError: the close reported a failed write (e.g. a network file system's full disk).
        """
        fd, self._fd = self._fd, None
        if fd is not None:
            with writing(self.path):
                os.close(fd)

    def __enter__(self) -> JsonlAppender:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close()
        return False

    def __del__(self):
        if getattr(self, "_fd", None) is not None:
            self.close()


def _line_start(fd: int, written: int) -> int | None:
    """Where the ``written`` bytes just appended to ``fd`` began, or None when ``fd`` has no offset (a pipe)."""
    try:
        return os.lseek(fd, 0, os.SEEK_CUR) - written  # O_APPEND: the offset is the end of that write
    except OSError:
        return None


def _cut(fd: int, size: int) -> bool:
    """Truncate ``fd`` to ``size`` bytes; whether it worked (a failure leaves the file as it was)."""
    try:
        os.ftruncate(fd, size)
    except OSError:
        return False
    return True


def _torn_tail_prefix(path: Path) -> bytes:
    """``b"\\n"`` when the regular file ``path`` is non-empty and does not end with a newline, else ``b""``."""
    try:
        with open(path, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode) or f.seek(0, os.SEEK_END) == 0:
                return b""
            f.seek(-1, os.SEEK_END)
            return b"" if f.read(1) == b"\n" else b"\n"
    except OSError:  # unreadable (write-only permission): nothing to mend
        return b""


def atomic_write(path: str | os.PathLike, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp_path)``, then rename the temporary file onto ``path``, so readers never see a partial file.

    If ``write`` raises, the temporary file is deleted, ``path`` is left as it was
    and the exception propagates, an :class:`OSError` (a full disk, a read-only
    folder) as a :class:`~navir_avsr.errors.WriteError` naming ``path``. ``write``
    must create the file at the path it is given (its name does not end in the
    target's suffix: pass a format explicitly to writers that guess one from the name).
    """
    with writing(path), AtomicFile(path) as f:
        write(f.tmp)


def temporary_owner(path: str | os.PathLike) -> int | None:
    """The PID a temporary's name carries (``.<name>.<pid>@<host>.<token>.tmp`` or an earlier form), or None
    for any other name. The PID is that of a process of :func:`temporary_host` (this host for earlier forms)."""
    name = Path(path).name
    for pattern in _OWNED_TMP:
        m = pattern.match(name)
        if m:
            return int(m["pid"])
    return None


def temporary_host(path: str | os.PathLike) -> str | None:
    """The host part (as :func:`host_name` writes it) of a ``.<name>.<pid>@<host>.<token>.tmp`` name, or None for
    any other name (the earlier forms carry no host: they were written on this host)."""
    m = _HOSTED_TMP.match(Path(path).name)
    return m["host"] if m else None


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return True  # not a PID this module writes: never taken for a dead one
    if pid == os.getpid():
        return True
    if os.name != "posix":
        return True  # no signal-0 probe here (os.kill would end the process): such temporaries are kept
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by another user
        return True
    return True


def is_stale_temporary(path: str | os.PathLike, *, max_age: float = STALE_TEMPORARY_AGE_S,
                       now: float | None = None) -> bool:
    """True when ``path`` is a temporary whose writer is provably gone, so deleting it breaks no write.

    A name carrying this host's name (:func:`temporary_host` equal to :func:`host_name`), or
    carrying a PID in an earlier form without a host, is stale when no process of this host has
    that PID (:func:`temporary_owner`; a live PID, even one reused by another program, keeps it;
    off POSIX, where no process can be probed, it is always kept). Any other name, another
    host's temporary included, is stale once unmodified for ``max_age`` seconds (``now`` defaults
    to the current time). A missing file is not stale.
    """
    p = Path(path)
    pid = temporary_owner(p)
    host = temporary_host(p)
    if pid is not None and (host is None or host == host_name()):
        return p.exists() and not _pid_alive(pid)
    try:
        mtime = p.stat().st_mtime
    except FileNotFoundError:
        return False
    return (time.time() if now is None else now) - mtime > max_age


def remove_stale_temporaries(folder: str | os.PathLike, pattern: str = ".*.tmp*", *,
                             max_age: float = STALE_TEMPORARY_AGE_S) -> list[Path]:
    """Delete the files of ``folder`` matching ``pattern`` that :func:`is_stale_temporary` calls stale.

    Returns the paths removed; a missing folder, or a file another process removed
    first, is no error.
    """
    root = Path(folder)
    if not root.is_dir():
        return []
    removed = []
    for tmp in root.glob(pattern):
        if tmp.is_file() and is_stale_temporary(tmp, max_age=max_age):
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed
