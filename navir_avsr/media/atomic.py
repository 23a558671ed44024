"""Atomic file writes: a reader finds the old file or the complete new one under a name, never a partial one.

A file is written under a hidden temporary name in the target's own folder
(``.<name>.<pid>.<token>.tmp``: no real suffix, so globs for finished files
such as ``*.npz`` never match it, and the final rename stays on one file
system) and renamed onto the target with :func:`os.replace` once complete.

A killed writer leaves its temporary behind. :func:`remove_stale_temporaries`
deletes such leftovers only when their writer is provably gone
(:func:`is_stale_temporary`), so a clean-up never breaks another process's
write in progress.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable
from pathlib import Path

__all__ = ["AtomicFile", "atomic_write", "STALE_TEMPORARY_AGE_S", "temporary_owner", "is_stale_temporary",
           "remove_stale_temporaries"]

#: Age (seconds since the last write) past which a temporary whose name carries no PID counts as stale.
#: Generous: no writer of this project keeps one temporary open for that long.
STALE_TEMPORARY_AGE_S: float = 3600.0

# ``.<name>.<pid>.<token>.tmp`` (AtomicFile), tried first: a token may be all digits, and read as
# the legacy form it would pass for the PID. Then ``.<name>.<pid>.tmp`` of earlier versions.
_OWNED_TMP = (re.compile(r"^\..+\.(?P<pid>\d+)\.[0-9a-f]+\.tmp$"), re.compile(r"^\..+\.(?P<pid>\d+)\.tmp$"))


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
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.{id(self):x}.tmp")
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


def atomic_write(path: str | os.PathLike, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp_path)``, then rename the temporary file onto ``path``, so readers never see a partial file.

    If ``write`` raises, the temporary file is deleted, ``path`` is left as it was
    and the exception propagates. ``write`` must create the file at the path it is
    given (its name does not end in the target's suffix: pass a format explicitly
    to writers that guess one from the name).
    """
    with AtomicFile(path) as f:
        write(f.tmp)


def temporary_owner(path: str | os.PathLike) -> int | None:
    """The PID a temporary's name carries (``.<name>.<pid>.<token>.tmp``), or None for any other name."""
    name = Path(path).name
    for pattern in _OWNED_TMP:
        m = pattern.match(name)
        if m:
            return int(m["pid"])
    return None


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

    A name carrying a PID (:func:`temporary_owner`) is stale when no process of
    this host has that PID (a live PID, even one reused by another program, keeps
    it; off POSIX, where no process can be probed, it is always kept); any other
    name is stale once unmodified for ``max_age`` seconds. A missing file is not
    stale. PIDs are this host's: a folder shared by writers on several hosts may
    lose another host's temporary whose PID happens to be free here.
    """
    p = Path(path)
    pid = temporary_owner(p)
    if pid is not None:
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
