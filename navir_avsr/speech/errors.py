"""The speech package's error base."""

from __future__ import annotations

from navir_avsr.errors import NavirError

__all__ = ["SynthesisError"]


class SynthesisError(NavirError, RuntimeError):
    """A speech engine is missing or unusable, or it failed on a text (base of every engine's error)."""
