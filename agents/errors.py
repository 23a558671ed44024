"""agents' exception base.

Every exception class defined in ``agents`` (the CLI's included) derives from
:class:`AgentsError`, itself a :class:`navir_avsr.errors.NavirError`, so
``except NavirError`` catches an error from any navir package.
"""

from navir_avsr.errors import NavirError

__all__ = ["AgentsError"]


class AgentsError(NavirError):
    """Base of agents' errors."""
