"""A folder corpus: recorded or imported clips on disk, read as a :class:`~navir_avsr.data.corpora.ClipCorpus`.

``navir corpus import`` writes one (:mod:`navir_avsr.data.importer`)::

    OUT/
      corpus.json          format tag, grammar, sample rate, fps, lip frame size, speakers, clip count
      manifest.jsonl       one line per clip: id, sentence, speaker, duration, frames, source files
      rejected.jsonl       one line per source clip the import skipped, with the reason
      clips/<id>.npz       the clip, as the synthetic corpus caches it (navir_avsr.data.corpus.write_clip_file)

Every file is written under a temporary name and renamed into place, and
``corpus.json`` goes last (an import that starts over removes it first): a folder
without it is an unfinished import and is never read as a corpus.

Splits (the same names as the synthetic corpus's): ``unseen`` holds out a seeded
:data:`HELDOUT_FRACTION` of the speakers (at least one; it needs two speakers),
``overlapped`` keeps every speaker and holds out that share of the distinct
sentences, ``all`` is every clip.
"""

from __future__ import annotations

import json
import os
import random
import re
import time
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from navir_avsr.lang.grammar import Grammar, GrammarError, grammar_key, grammar_named
from navir_avsr.media.clip import Clip, atomic_write
from navir_avsr.runtime.atomic import remove_stale_temporaries
from navir_avsr.runtime.versions import __version__

from .corpora import CorpusError, jsonl_objects
from .corpus import CorpusSpec, read_clip_file, resolve_split, write_clip_file

__all__ = ["FolderCorpus", "FolderItem", "FolderCorpusWriter", "FORMAT", "FORMAT_VERSION", "HELDOUT_FRACTION",
           "clip_id_for", "safe_name"]

FORMAT = "navir-folder-corpus"
FORMAT_VERSION = 1
#: Share of speakers (``unseen``) or of distinct sentences (``overlapped``) held out for test:
#: the synthetic corpus's overlapped share.
HELDOUT_FRACTION = CorpusSpec.heldout_fraction
_SPLIT_SEED = 0
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def safe_name(text: str) -> str:
    """``text`` as a file name: letters, digits, ``_``, ``.`` and ``-`` kept, anything else ``_``."""
    return _UNSAFE.sub("_", text).strip("._") or "clip"


def clip_id_for(speaker: str, name: str) -> str:
    """A file-safe clip id ``<speaker>-<name>`` (see :func:`safe_name`)."""
    return safe_name(f"{speaker}-{name}")


@dataclass(frozen=True)
class FolderItem:
    """One clip of a folder corpus."""

    clip_id: str
    sentence: str
    speaker: str
    has_video: bool = True


class FolderCorpus:
    """The corpus under ``root`` (written by :class:`FolderCorpusWriter`).

    Args:
        root: the folder.
        needs_video: keep only clips with lip video (for video and audio-visual models).

    Raises:
        CorpusError: no such folder, no ``corpus.json`` (not a corpus, or an unfinished import),
            an unknown format or grammar, a damaged manifest, or no clip left.
    """

    def __init__(self, root: str | os.PathLike, *, needs_video: bool = False) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise CorpusError(f"{self.root}: no such corpus folder (write one with 'navir corpus import')")
        meta_path = self.root / "corpus.json"
        if not meta_path.is_file():
            raise CorpusError(f"{self.root}: no corpus.json, so not a folder corpus or an unfinished import "
                              f"(run 'navir corpus import DIR --out {self.root}' again)")
        try:
            self.meta: dict[str, Any] = json.loads(meta_path.read_text())
        except (OSError, ValueError) as exc:
            raise CorpusError(f"{meta_path}: unreadable ({exc})") from exc
        if self.meta.get("format") != FORMAT:
            raise CorpusError(f"{meta_path}: not a navir folder corpus (format {self.meta.get('format')!r})")
        if self.meta.get("format_version") != FORMAT_VERSION:
            raise CorpusError(f"{meta_path}: folder corpus version {self.meta.get('format_version')!r}; "
                              f"this navir reads version {FORMAT_VERSION}")
        try:
            self.grammar: Grammar = grammar_named(self.meta.get("grammar", "navir"))
        except GrammarError as exc:
            raise CorpusError(f"{meta_path}: {exc}") from exc
        self._items = self._read_manifest(needs_video)

    def _read_manifest(self, needs_video: bool) -> list[FolderItem]:
        path = self.root / "manifest.jsonl"
        items: list[FolderItem] = []
        for n, row in jsonl_objects(path):
            try:
                items.append(FolderItem(str(row["id"]), str(row["sentence"]), str(row["speaker"]),
                                        bool(row.get("video", True))))
            except (KeyError, TypeError) as exc:
                raise CorpusError(f"{path}:{n}: not a manifest line ({exc})") from exc
        if needs_video:
            items = [it for it in items if it.has_video]
        if not items:
            what = " with video" if needs_video else ""
            raise CorpusError(f"{self.root}: the corpus holds no clip{what}")
        return sorted(items, key=lambda it: (it.speaker, it.clip_id))

    # -- the ClipCorpus interface ----------------------------------------------------
    @property
    def speakers(self) -> tuple[str, ...]:
        """Every speaker, sorted."""
        return tuple(sorted({it.speaker for it in self._items}))

    @cached_property
    def heldout_speakers(self) -> frozenset[str]:
        """The ``unseen`` protocol's test speakers (a seeded share, at least one)."""
        speakers = list(self.speakers)
        if len(speakers) < 2:
            raise CorpusError(f"{self.root}: the unseen-speaker split needs at least 2 speakers; this corpus has "
                              f"{len(speakers)} (use --split all, or the overlapped protocol)")
        random.Random(_SPLIT_SEED).shuffle(speakers)
        return frozenset(speakers[:min(len(speakers) - 1, max(1, round(HELDOUT_FRACTION * len(speakers))))])

    @cached_property
    def heldout_sentences(self) -> frozenset[str]:
        """The ``overlapped`` protocol's test sentences (a seeded share of the distinct ones, at least one)."""
        sentences = sorted({it.sentence for it in self._items})
        if len(sentences) < 2:
            raise CorpusError(f"{self.root}: the overlapped split needs at least 2 distinct sentences; "
                              f"this corpus has {len(sentences)} (use --split all)")
        random.Random(_SPLIT_SEED).shuffle(sentences)
        return frozenset(sentences[:min(len(sentences) - 1, max(1, round(HELDOUT_FRACTION * len(sentences))))])

    def items(self, split: str = "train", protocol: str = "unseen") -> list[FolderItem]:
        """The clips of one split, ordered by speaker then id (see the module docstring for the splits).

        Raises:
            ValueError: an unknown split or protocol.
            CorpusError: a split this corpus cannot make (one speaker, one sentence).
        """
        split, protocol = resolve_split(split, protocol)
        if split == "all":
            return list(self._items)
        test = split == "test"
        if protocol == "unseen":
            held = self.heldout_speakers
            return [it for it in self._items if (it.speaker in held) == test]
        held = self.heldout_sentences
        return [it for it in self._items if (it.sentence in held) == test]

    def load(self, item: FolderItem) -> Clip:
        """The clip of ``item`` (frames exactly as imported).

        Raises:
            CorpusError: its file is missing or damaged.
        """
        path = self.path(item)
        try:
            return read_clip_file(path)
        except Exception as exc:  # np.load raises OSError, ValueError, KeyError, zipfile errors...
            raise CorpusError(f"{path}: missing or damaged clip file ({type(exc).__name__}: {exc})") from None

    def speaker_of(self, item: FolderItem) -> str:
        return item.speaker

    def path(self, item: FolderItem) -> Path:
        return self.root / "clips" / f"{item.clip_id}.npz"

    def __len__(self) -> int:
        return len(self._items)

    def __repr__(self) -> str:
        return (f"FolderCorpus({str(self.root)!r}: {len(self)} clips, {self.grammar.name}, "
                f"speakers {', '.join(self.speakers)})")


class FolderCorpusWriter:
    """Writes a folder corpus clip by clip; :meth:`finish` makes it readable.

    Args:
        out: the corpus folder: new, empty, or an earlier folder corpus (replaced: its
            ``corpus.json`` is removed first, so it is not served while this writer works).
        grammar: the language of the clips.

    Raises:
        CorpusError: ``out`` exists and holds something else than a folder corpus.
    """

    def __init__(self, out: str | os.PathLike, grammar: Grammar) -> None:
        self.root = Path(out)
        self.grammar = grammar
        self.key = grammar_key(grammar)
        if self.root.exists() and not self.root.is_dir():
            raise CorpusError(f"{self.root} exists and is not a folder")
        if self.root.is_dir() and any(self.root.iterdir()) and not (self.root / "corpus.json").is_file() \
                and not (self.root / "clips").is_dir():
            raise CorpusError(f"{self.root} exists and is not a navir folder corpus; give a new or empty folder")
        self.clip_dir = self.root / "clips"
        self.clip_dir.mkdir(parents=True, exist_ok=True)
        (self.root / "corpus.json").unlink(missing_ok=True)  # from here on, nothing here is served
        for old in self.clip_dir.iterdir():  # an earlier import's clips
            if old.is_file() and old.suffix == ".npz":
                old.unlink()
        # A killed writer's temporaries; a live process's are left to it (its rename would fail).
        remove_stale_temporaries(self.clip_dir, "*.tmp")
        self.rows: list[dict[str, Any]] = []
        self._ids: set[str] = set()

    def unique_id(self, speaker: str, name: str) -> str:
        """A clip id not used yet in this corpus (``-2``, ``-3``... appended on a clash)."""
        base = clip_id_for(speaker, name)
        cid, n = base, 1
        while cid in self._ids:
            n += 1
            cid = f"{base}-{n}"
        return cid

    def add(self, clip_id: str, clip: Clip, *, has_video: bool, source: dict[str, Any] | None = None) -> Path:
        """Write one clip (atomically) and remember its manifest line."""
        if clip_id in self._ids:
            raise ValueError(f"clip id {clip_id!r} written twice")
        path = self.clip_dir / f"{clip_id}.npz"
        write_clip_file(path, clip)
        self._ids.add(clip_id)
        self.rows.append({"id": clip_id, "sentence": clip.sentence, "speaker": clip.speaker,
                          "duration": round(clip.duration, 4), "n_frames": int(len(clip.frames)),
                          "video": bool(has_video), "source": source or {}})
        return path

    def finish(self, *, rejected: Iterable[dict[str, Any]] = (), info: dict[str, Any] | None = None) -> Path:
        """Write ``manifest.jsonl``, ``rejected.jsonl`` and, last, ``corpus.json``; returns the root.

        Raises:
            CorpusError: no clip was written (an empty corpus is not made readable).
        """
        rejected = list(rejected)
        atomic_write(self.root / "rejected.jsonl",
                     lambda p: Path(p).write_text("".join(json.dumps(r) + "\n" for r in rejected)))
        if not self.rows:
            raise CorpusError(f"{self.root}: no clip was usable, so no corpus was written "
                              f"({len(rejected)} rejected; see rejected.jsonl)")
        atomic_write(self.root / "manifest.jsonl",
                     lambda p: Path(p).write_text("".join(json.dumps(r) + "\n" for r in self.rows)))
        first = read_clip_file(self.clip_dir / f"{self.rows[0]['id']}.npz")
        meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "grammar": self.key,
                "sample_rate": first.sample_rate, "fps": first.fps, "frame_size": list(first.frame_size),
                "clips": len(self.rows), "rejected": len(rejected),
                "speakers": sorted({r["speaker"] for r in self.rows}),
                "navir_avsr": __version__, "created": time.strftime("%Y-%m-%dT%H:%M:%S"), **(info or {})}
        atomic_write(self.root / "corpus.json", lambda p: Path(p).write_text(json.dumps(meta, indent=2) + "\n"))
        return self.root
