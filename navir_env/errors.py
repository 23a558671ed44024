"""navir_env's exceptions: one base, :class:`EnvError`, and a class per kind of fault.

Each class also keeps the builtin base that gymnasium users and older callers catch
(``except ValueError`` around a bad action keeps working). tests/test_errors.py checks that
every navir_env exception class derives from :class:`EnvError`, and that the env's bad-input
paths raise them.
"""

from navir_avsr.errors import NavirError

__all__ = ["EnvError", "EnvValueError", "EnvKeyError", "EnvStateError", "RenderError"]


class EnvError(NavirError):
    """Base of navir_env's errors."""


class EnvValueError(EnvError, ValueError):
    """A bad argument: a keyword of ``gym.make``, a reset option, a layout, an action, a clip."""


class EnvKeyError(EnvError, KeyError):
    """An unknown name: an object, a pose."""


class EnvStateError(EnvError, RuntimeError):
    """A call out of order (``step`` before ``reset``) or a state the env cannot reach (a layout, a hold pose)."""


class RenderError(EnvError, RuntimeError):
    """Offscreen rendering cannot start: no OpenGL backend makes a context here."""
