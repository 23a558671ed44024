"""The speech package's error base."""

from __future__ import annotations

__all__ = ["SynthesisError"]


class SynthesisError(RuntimeError):
    """A speech engine is missing or unusable, or it failed on a text (base of every engine's error)."""
