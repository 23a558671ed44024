"""Atomic file writes: a reader finds the old file or the complete new one under a name, never a partial one.

A file is written under a hidden temporary name in the target's own folder
(``.<name>.<pid>.<token>.tmp``: no real suffix, so globs for finished files
such as ``*.npz`` never match it, and the final rename stays on one file
system) and renamed onto the target with :func:`os.replace` once complete.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

__all__ = ["AtomicFile", "atomic_write"]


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
