"""navir_env's exception base.

navir_env defines no exception class of its own yet: its ``raise`` sites use
builtins (``ValueError``/``KeyError`` for a bad argument, ``RuntimeError`` for a
state it cannot reach or a call out of order, ``NotImplementedError`` for an
abstract method), and stay so. A future navir_env exception class must derive from
:class:`EnvError` (and may keep a builtin base as well); tests/test_errors.py
enforces this.
"""

from navir_avsr.errors import NavirError

__all__ = ["EnvError"]


class EnvError(NavirError):
    """Base of navir_env's errors."""
