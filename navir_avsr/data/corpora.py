"""What a corpus is, for training and evaluation, and the ``--corpus SPEC`` that picks one.

A *clip corpus* (:class:`ClipCorpus`) is anything with

* ``grammar``: the :class:`~navir_avsr.lang.grammar.Grammar` its sentences belong to; a
  model trained on it emits that grammar's vocabulary and records its key
  (``config["grammar"]``), and the beam decoder searches that grammar;
* ``items(split="train", protocol="unseen")``: the clips of a split in a fixed
  order (split names as :func:`navir_avsr.data.corpus.resolve_split` reads them:
  ``train``/``test`` of the ``unseen`` or ``overlapped`` protocol, a protocol's
  name for its test split, ``all``); each item has ``clip_id`` and ``sentence``
  (the ground truth: used to train and to score, never shown to a recognizer);
* ``load(item) -> Clip``: the clean clip (16 kHz audio, 25 fps lip frames);
* ``speaker_of(item) -> str``: who says it.

Three kinds fit: the synthetic :class:`navir_avsr.data.corpus.Corpus` (the default),
a folder corpus written by ``navir corpus import`` (:class:`navir_avsr.data.folder.FolderCorpus`)
and the real GRID corpus (:class:`navir_avsr.data.grid.GridClipCorpus`: GRID grammar, LipNet splits).

``--corpus SPEC``: ``grid:ROOT`` is the GRID corpus under ``ROOT``; anything else
is the path of a folder corpus.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from navir_avsr.errors import NavirError
from navir_avsr.lang.grammar import Grammar
from navir_avsr.media.clip import Clip

__all__ = ["ClipCorpus", "CorpusError", "GRID_PREFIX", "speakers_in", "describe_corpus", "jsonl_objects"]

#: ``--corpus grid:ROOT`` names a GRID root.
GRID_PREFIX = "grid:"


class CorpusError(NavirError, ValueError):
    """A corpus that cannot be used: a bad ``--corpus`` spec, a missing or malformed corpus
    folder, a split it cannot make (too few speakers or sentences), or a clip ``import`` rejects."""


def jsonl_objects(path: Path) -> Iterator[tuple[int, dict]]:
    """``(line number, object)`` for every non-blank line of a JSON-lines file.

    Raises:
        CorpusError: the file cannot be read, or a line is not a JSON object (file and line named).
    """
    import json

    try:
        lines = Path(path).read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise CorpusError(f"{path}: unreadable ({exc})") from exc
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError as exc:
            raise CorpusError(f"{path}:{n}: not a JSON line ({exc})") from exc
        if not isinstance(row, dict):
            raise CorpusError(f"{path}:{n}: expected a JSON object, got {type(row).__name__}")
        yield n, row


@runtime_checkable
class ClipCorpus(Protocol):
    """The interface :class:`navir_avsr.training.trainer.Trainer` and
    :func:`navir_avsr.training.evaluate.evaluate` use."""

    grammar: Grammar

    def items(self, split: str = "train", protocol: str = "unseen") -> list[Any]:
        """The clips of one split, in a fixed order (each with ``clip_id`` and ``sentence``)."""
        ...

    def load(self, item: Any) -> Clip:
        """The clean clip of ``item``."""
        ...

    def speaker_of(self, item: Any) -> str:
        """The id of the speaker who says ``item``."""
        ...


def speakers_in(corpus: ClipCorpus, items: Iterable[Any]) -> list[str]:
    """The speakers of ``items``, in order of first appearance."""
    return list(dict.fromkeys(corpus.speaker_of(it) for it in items))


def describe_corpus(corpus: Any) -> dict | None:
    """What evaluation results record about the corpus: the synthetic spec's seed and fingerprint,
    else the corpus's kind and root."""
    spec = getattr(corpus, "spec", None)
    if spec is not None and hasattr(spec, "fingerprint"):
        return {"seed": spec.seed, "fingerprint": spec.fingerprint}
    root = getattr(corpus, "root", None)
    if root is None:
        return None
    return {"kind": type(corpus).__name__, "root": str(root), "grammar": corpus.grammar.name}


