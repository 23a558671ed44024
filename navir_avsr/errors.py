"""The root of navir's exception hierarchy.

Every exception class defined in ``navir_avsr``, ``navir_env`` and ``agents``
derives from :class:`NavirError`, so a caller can catch anything navir raises
on purpose with one ``except NavirError`` (and still tell it apart from a bug,
which surfaces as a plain builtin exception). Each package has its own base
below this one (``navir_env.errors.EnvError``, ``agents.errors.AgentsError``;
navir_avsr's classes derive from :class:`NavirError` directly). A concrete
class also keeps the builtin base it had (e.g. ``ValueError``), so existing
``except ValueError`` callers keep working.

:class:`WriteError` lives here too, beside the root: every layer that writes files raises it
(:mod:`navir_avsr.runtime.atomic` first), and the ``navir`` command reports it in one line
without importing the layers that raised it.

This module imports nothing, so any layer may import it.
"""

__all__ = ["NavirError", "WriteError"]


class NavirError(Exception):
    """Base of every error navir raises (all three packages)."""


class WriteError(NavirError, OSError):
    """A file or folder navir writes cannot be written: a full disk, a file-size limit, a read-only folder, ...

    An :class:`OSError` whose ``errno`` and ``strerror`` are the failed call's and whose ``filename`` is
    the path navir meant to write (the target, not a temporary beside it), so ``except OSError`` callers
    keep working (a specific subclass such as ``FileNotFoundError`` does not match it). ``str()`` is one
    line: ``cannot write PATH: REASON``, then ``; HINT`` when :attr:`hint` is set. A writer that knows
    what it leaves behind and how to continue sets :attr:`hint` (e.g. "the 12 episodes before are kept,
    whole lines (--resume continues)") before letting the error go on.
    """

    #: What is left and how to continue, or empty.
    hint: str = ""

    @classmethod
    def of(cls, exc: OSError, path: object) -> "WriteError":
        """The :class:`WriteError` for ``exc`` raised while writing ``path``; ``exc`` itself when it is one."""
        if isinstance(exc, WriteError):
            return exc
        return cls(exc.errno, exc.strerror or str(exc) or type(exc).__name__, str(path))

    def __str__(self) -> str:
        reason = self.strerror if self.strerror is not None else (self.args[0] if self.args else "failed")
        return f"cannot write {self.filename}: {reason}" + (f"; {self.hint}" if self.hint else "")
