"""The root of navir's exception hierarchy.

Every exception class defined in ``navir_avsr``, ``navir_env`` and ``agents``
derives from :class:`NavirError`, so a caller can catch anything navir raises
on purpose with one ``except NavirError`` (and still tell it apart from a bug,
which surfaces as a plain builtin exception). Each package has its own base
below this one (``navir_env.errors.EnvError``, ``agents.errors.AgentsError``;
navir_avsr's classes derive from :class:`NavirError` directly). A concrete
class also keeps the builtin base it had (e.g. ``ValueError``), so existing
``except ValueError`` callers keep working.

This module imports nothing, so any layer may import it.
"""

__all__ = ["NavirError"]


class NavirError(Exception):
    """Base of every error navir raises (all three packages)."""
