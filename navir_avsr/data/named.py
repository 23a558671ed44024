"""The corpus a ``--corpus`` spec names: ``grid:ROOT`` (GRID) or the path of a folder corpus.

Apart from :mod:`.corpora` (the interface every corpus keeps), so that the interface imports none
of the corpora that implement it.
"""

from __future__ import annotations

import os
from pathlib import Path

from .corpora import GRID_PREFIX, ClipCorpus, CorpusError

__all__ = ["open_corpus"]


def open_corpus(spec: str | os.PathLike, *, cache_dir: str | os.PathLike | None = None,
                needs_video: bool = False) -> ClipCorpus:
    """The corpus ``spec`` names: ``grid:ROOT`` (GRID) or the path of a folder corpus.

    Args:
        cache_dir: cache root for GRID's cropped clips (default ``$NAVIR_CACHE`` or ``~/.cache/navir``).
        needs_video: keep only clips with lip video (a folder corpus may hold audio-only clips).

    Raises:
        CorpusError: an empty spec, a missing root or folder, or a folder that is no corpus.
    """
    text = os.fspath(spec)
    if not text.strip():
        raise CorpusError("--corpus needs a value: a folder written by 'navir corpus import', or grid:ROOT")
    if text.startswith(GRID_PREFIX):
        from .grid import GridClipCorpus, GridLayoutError

        root = text[len(GRID_PREFIX):]
        if not root:
            raise CorpusError("grid: needs the GRID root folder, e.g. --corpus grid:/data/GRID")
        try:
            return GridClipCorpus(root, cache_dir=cache_dir)
        except GridLayoutError as exc:
            raise CorpusError(str(exc)) from exc
    from .folder import FolderCorpus

    return FolderCorpus(Path(text).expanduser(), needs_video=needs_video)
