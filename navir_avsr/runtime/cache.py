"""Where navir keeps what it can rebuild: corpora, clip caches, bench work folders."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["default_cache_dir"]


def default_cache_dir() -> Path:
    """``$NAVIR_CACHE``, else ``~/.cache/navir``."""
    return Path(os.environ.get("NAVIR_CACHE") or Path.home() / ".cache" / "navir")
