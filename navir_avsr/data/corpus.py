"""Seeded synthetic audio-visual corpora of spoken NAVIR commands.

A corpus is every sentence of the grammar spoken by every speaker of two
disjoint pools: *training* speakers and *unseen* speakers (whole accents and
voice variants held out, see :mod:`navir_avsr.speech.speakers`).  Two
evaluation protocols select from it:

``unseen``      train: training speakers x all sentences;
                test:  unseen speakers x all sentences.
``overlapped``  train: training speakers x 80 % of the sentences;
                test:  training speakers x the other 20 % (shared speakers,
                disjoint sentences, as the paper's NAVIR and GRID-overlapped splits).

Clips are stored clean.  Machinery noise is mixed in when a clip is used
(training augmentation, evaluation, export), so one cache serves every SNR.

Cache layout (``$NAVIR_CACHE`` or ``~/.cache/navir``)::

    corpus/<name>-<fingerprint>/
        spec.json             the CorpusSpec and code version that made it
        clips/<clip_id>.npz   audio, frames and the clip record

Every clip file is written under a temporary name and renamed into place, so
an interrupted build leaves only complete clips and resumes where it stopped.
A build removes the temporaries of writers that are gone (killed), never those
of processes still writing into the same cache
(:func:`navir_avsr.runtime.atomic.remove_stale_temporaries`).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import random
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from navir_avsr.lang.grammar import NAVIR, Grammar
from navir_avsr.media.clip import Clip, WordSpan, atomic_write
from navir_avsr.media.spec import FPS, LIP_SHAPE, SAMPLE_RATE
from navir_avsr.runtime.atomic import remove_stale_temporaries
from navir_avsr.runtime.backends import Backend, JobFailure, LocalBackend
from navir_avsr.runtime.cache import default_cache_dir
from navir_avsr.runtime.versions import __version__

__all__ = ["CorpusSpec", "Corpus", "CorpusItem", "chatter_corpus", "PROTOCOLS", "SPLITS",
           "resolve_split", "write_clip_file", "read_clip_file", "clip_file_bytes"]

PROTOCOLS = ("unseen", "overlapped")
#: Split names accepted by :meth:`Corpus.items`: ``train``/``test`` of a
#: protocol, a protocol's name as shorthand for its test split, or ``all``
#: (every clip, whatever the protocol).
SPLITS = ("train", "test") + PROTOCOLS + ("all",)

#: Bumped whenever synthesis changes what a clip looks or sounds like, so
#: stale caches are never mistaken for current ones.
CLIP_FORMAT = 1


def resolve_split(split: str, protocol: str = "unseen") -> tuple[str, str]:
    """``(split, protocol)`` with a protocol's name read as its test split; every corpus's ``items`` uses it.

    Returns:
        ``("train" | "test" | "all", protocol)``.

    Raises:
        ValueError: an unknown split or protocol.
    """
    if split in PROTOCOLS:
        protocol, split = split, "test"
    if split not in ("train", "test", "all"):
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; expected one of {PROTOCOLS}")
    return split, protocol


@dataclass(frozen=True)
class CorpusSpec:
    """Everything that determines a corpus's content.

    Attributes:
        name: label of the cache folder.
        seed: draws the speakers, the held-out sentences and every clip's randomness.
        train_speakers: size of the training-speaker pool.
        unseen_speakers: size of the unseen-speaker pool.
        heldout_fraction: share of sentences held out by the overlapped protocol.
        sample_rate: audio rate of the clips.
        fps: lip-video frame rate.
        frame_size: lip frames' (height, width).
        voices: voice set of the training pool (:data:`navir_avsr.speech.speakers.VOICE_SETS`):
            ``espeak`` (the first corpora) or ``wide`` (espeak-ng and flite, wider
            pitch and tempo); the unseen pool is the same for both.
        train_sentences: sentences each training speaker says (0: all of them).
            Speaker ``i`` says a contiguous run of one seeded permutation of the
            sentences, starting where speaker ``i-1``'s ended, so every sentence
            is said about equally often; many voices with fewer sentences each
            is what unseen-voice accuracy needs.
    """

    name: str = "navir"
    seed: int = 0
    train_speakers: int = 20
    unseen_speakers: int = 8
    heldout_fraction: float = 0.2
    sample_rate: int = SAMPLE_RATE
    fps: float = FPS
    frame_size: tuple[int, int] = LIP_SHAPE
    voices: str = "espeak"
    train_sentences: int = 0

    def __post_init__(self) -> None:
        if self.train_speakers < 1 or self.unseen_speakers < 1:
            raise ValueError("a corpus needs at least one training and one unseen speaker")
        if not 0.0 < self.heldout_fraction < 1.0:
            raise ValueError(f"heldout_fraction must lie in (0, 1), got {self.heldout_fraction}")
        object.__setattr__(self, "frame_size", tuple(int(x) for x in self.frame_size))
        from navir_avsr.speech.speakers import VOICE_SETS

        if self.voices not in VOICE_SETS:
            raise ValueError(f"unknown voice set {self.voices!r}; expected one of {VOICE_SETS}")
        if self.train_sentences < 0:
            raise ValueError(f"train_sentences must be >= 0 (0: all), got {self.train_sentences}")

    @property
    def fingerprint(self) -> str:
        fields = asdict(self)
        # Fields added after the first corpora count only when set, so those caches keep their names.
        for name, default in (("voices", "espeak"), ("train_sentences", 0)):
            if fields[name] == default:
                del fields[name]
        blob = json.dumps({**fields, "clip_format": CLIP_FORMAT}, sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:10]


@dataclass(frozen=True)
class CorpusItem:
    """One clip of a corpus, before synthesis: who says what, with which seed."""

    clip_id: str
    sentence: str
    speaker_index: int
    speaker_pool: str  # "train" or "unseen"
    seed: int


class Corpus:
    """A seeded corpus with an on-disk cache of clean clips.

    Args:
        spec: what to generate.
        cache_dir: root of the cache (default :func:`default_cache_dir`).
        grammar: the language spoken (NAVIR by default).
    """

    def __init__(self, spec: CorpusSpec | None = None, cache_dir: str | os.PathLike | None = None,
                 grammar: Grammar = NAVIR):
        self.spec = spec or CorpusSpec()
        self.grammar = grammar
        self.cache_dir = Path(cache_dir or default_cache_dir())
        self.root = self.cache_dir / "corpus" / f"{self.spec.name}-{self.spec.fingerprint}"
        self.clip_dir = self.root / "clips"

    # -- membership ----------------------------------------------------------
    @cached_property
    def speakers(self) -> dict[str, list]:
        """The two speaker pools, ``{"train": [...], "unseen": [...]}``."""
        from navir_avsr.speech import speaker_pool

        return {
            "train": speaker_pool("train", self.spec.train_speakers, seed=self.spec.seed, voices=self.spec.voices),
            "unseen": speaker_pool("unseen", self.spec.unseen_speakers, seed=self.spec.seed),
        }

    @cached_property
    def heldout_sentences(self) -> frozenset[str]:
        """Sentences the overlapped protocol keeps out of training."""
        sentences = sorted(self.grammar.sentences)
        random.Random(self.spec.seed).shuffle(sentences)
        n = max(1, round(len(sentences) * self.spec.heldout_fraction))
        return frozenset(sentences[:n])

    def item(self, pool: str, speaker_index: int, sentence: str) -> CorpusItem:
        """The clip of ``sentence`` said by speaker ``speaker_index`` of ``pool`` (``train``/``unseen``)."""
        speaker = self.speakers[pool][speaker_index]
        key = f"{self.spec.seed}|{speaker.id}|{sentence}".encode()
        digest = hashlib.sha1(key).hexdigest()
        clip_id = f"{speaker.id}-{sentence.replace(' ', '_')}"
        return CorpusItem(clip_id, sentence, speaker_index, pool, int(digest[:12], 16))

    def items(self, split: str = "train", protocol: str = "unseen") -> list[CorpusItem]:
        """The clips of one split, in a fixed order.

        Args:
            split: ``train`` or ``test`` of ``protocol``; ``unseen`` or
                ``overlapped`` name that protocol's test split; ``all`` is every clip.
            protocol: ``unseen`` or ``overlapped`` (see the module docstring).
        """
        split, protocol = resolve_split(split, protocol)
        if split == "all":
            return self.all_items()
        sentences = self.grammar.sentences
        if protocol == "unseen":
            pool = "train" if split == "train" else "unseen"
            chosen = set(sentences)
        else:
            pool = "train"
            held = self.heldout_sentences
            chosen = {s for s in sentences if (s in held) == (split == "test")}
        return [self.item(pool, i, s) for i in range(len(self.speakers[pool]))
                for s in self.sentences_of(pool, i) if s in chosen]

    def sentences_of(self, pool: str, speaker_index: int) -> list[str]:
        """The sentences speaker ``speaker_index`` of ``pool`` says, in grammar order (see ``train_sentences``)."""
        sentences = list(self.grammar.sentences)
        k = self.spec.train_sentences
        if pool != "train" or not k or k >= len(sentences):
            return sentences
        perm = np.random.default_rng([self.spec.seed, 0x5E7]).permutation(len(sentences))
        picked = {int(perm[(speaker_index * k + j) % len(sentences)]) for j in range(k)}
        return [s for i, s in enumerate(sentences) if i in picked]

    def speaker_of(self, item: CorpusItem) -> str:
        """The id of the speaker who says ``item``."""
        return self.speakers[item.speaker_pool][item.speaker_index].id

    def all_items(self) -> list[CorpusItem]:
        """Every clip the corpus holds (both speaker pools, all sentences)."""
        return self.items("train", "unseen") + self.items("test", "unseen")

    # -- cache ---------------------------------------------------------------
    def path(self, item: CorpusItem) -> Path:
        return self.clip_dir / f"{item.clip_id}.npz"

    def is_cached(self, item: CorpusItem) -> bool:
        return self.path(item).is_file()

    def missing(self, items: Iterable[CorpusItem]) -> list[CorpusItem]:
        return [it for it in items if not self.is_cached(it)]

    def build(self, items: Sequence[CorpusItem] | None = None, *, workers: int | None = None,
              progress: bool = True, backend: Backend | None = None) -> int:
        """Synthesise and cache every missing clip of ``items`` (all by default).

        Runs in ``workers`` processes of this machine (default: all cores), which write the clip files,
        or on ``backend`` (:mod:`navir_avsr.runtime.backends`); the workers of a backend that does not
        share this machine's files (``RayBackend``) synthesise and this process writes, so a cluster
        needs no shared folder. Resumes an interrupted build: clips already cached are skipped, and
        each file appears complete or not at all. Returns the number of clips synthesised now.

        Raises:
            RuntimeError: a clip failed to synthesise (the clips written before it stay cached).
        """
        items = self.all_items() if items is None else list(items)
        todo = self.missing(items)
        self._write_spec()
        self._remove_stale_temporaries()
        if not todo:
            return 0
        if backend is None:
            backend = LocalBackend(max(1, min(workers or os.cpu_count() or 1, len(todo))))
        from tqdm.auto import tqdm

        bar = tqdm(total=len(todo), desc=f"corpus {self.spec.name}", unit="clip", disable=not progress)
        self.clip_dir.mkdir(parents=True, exist_ok=True)
        # Local workers write their clips themselves: a ~100 KB result cut by a worker killed while sending
        # it would leave the pool's result pipe half-read.
        job = _worker_build if backend.shares_files else _worker_synthesise
        try:
            for pos, blob in backend.imap_unordered(job, todo, initializer=_worker_init, initargs=(self,)):
                if isinstance(blob, JobFailure):
                    raise RuntimeError(f"cannot synthesise {todo[pos].clip_id} ({todo[pos].sentence!r}): "
                                       f"{blob.error}")
                if blob is not None:
                    atomic_write(self.path(todo[pos]), lambda p, b=blob: Path(p).write_bytes(b))
                bar.update()
        finally:
            bar.close()
        return len(todo)

    def load(self, item: CorpusItem) -> Clip:
        """The clean clip of ``item``, synthesised and cached first if needed."""
        path = self.path(item)
        if not path.is_file():
            return self._synthesise_and_store(item)
        try:
            return read_clip_file(path)
        except Exception:  # a damaged file is rebuilt, never served
            path.unlink(missing_ok=True)
            return self._synthesise_and_store(item)

    def iter_clips(self, items: Sequence[CorpusItem], *, progress: bool = False) -> Iterator[tuple[CorpusItem, Clip]]:
        from tqdm.auto import tqdm

        for it in tqdm(items, desc="clips", unit="clip", disable=not progress):
            yield it, self.load(it)

    def synthesise(self, item: CorpusItem) -> Clip:
        """Speak ``item`` afresh (no cache)."""
        from navir_avsr.speech import speak

        speaker = self.speakers[item.speaker_pool][item.speaker_index]
        return speak(
            item.sentence,
            speaker,
            seed=item.seed,
            sample_rate=self.spec.sample_rate,
            fps=self.spec.fps,
            size=self.spec.frame_size,
            grammar=self.grammar,
        )

    def _synthesise_and_store(self, item: CorpusItem) -> Clip:
        clip = self.synthesise(item)
        self.clip_dir.mkdir(parents=True, exist_ok=True)
        write_clip_file(self.path(item), clip)
        return clip

    def _remove_stale_temporaries(self) -> None:
        # A killed writer leaves its temporary behind (readers never look at them). Other processes
        # sharing the cache (builds, exports, evaluations) may be writing theirs right now: only
        # those whose writer is provably gone go.
        remove_stale_temporaries(self.clip_dir)

    def _write_spec(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        spec_path = self.root / "spec.json"
        if not spec_path.is_file():
            blob = {"spec": asdict(self.spec), "clip_format": CLIP_FORMAT, "navir_avsr": __version__}
            atomic_write(spec_path, lambda p: Path(p).write_text(json.dumps(blob, indent=2) + "\n"))


def write_clip_file(path: str | os.PathLike, clip: Clip) -> None:
    """Write ``clip`` as one compressed ``.npz`` (audio, frames, its JSON record), atomically.

    The cache's clip file; folder corpora (:mod:`navir_avsr.data.folder`) and the GRID cache use it too.
    """
    blob = clip_file_bytes(clip)
    atomic_write(path, lambda p: Path(p).write_bytes(blob))


def clip_file_bytes(clip: Clip) -> bytes:
    """The bytes of ``clip``'s file (:func:`write_clip_file`), for a process that writes what another made."""
    buf = io.BytesIO()
    np.savez_compressed(buf, audio=clip.audio, frames=clip.frames, record=np.array(json.dumps(clip.record())))
    return buf.getvalue()


def read_clip_file(path: str | os.PathLike) -> Clip:
    """The clip of a file written by :func:`write_clip_file`, frames exactly as written.

    Raises:
        OSError, ValueError or KeyError: a missing or damaged file (callers rebuild or report it).
    """
    with np.load(path, allow_pickle=False) as z:
        rec = json.loads(str(z["record"]))
        audio, frames = z["audio"], z["frames"]
    return _clip_from_record(audio, frames, rec)


def _clip_from_record(audio: np.ndarray, frames: np.ndarray, rec: dict) -> Clip:
    return Clip(
        audio=audio.astype(np.float32, copy=False),
        sample_rate=int(rec["sample_rate"]),
        frames=frames,
        fps=float(rec["fps"]),
        sentence=rec["sentence"],
        words=tuple(WordSpan(w, s, e) for w, s, e in rec["words"]),
        speaker=rec["speaker"],
        noise=rec.get("noise"),
        snr_db=rec.get("snr_db"),
        meta=rec.get("meta", {}),
    )


_WORKER_CORPUS: Corpus | None = None


def _worker_init(corpus: Corpus) -> None:
    global _WORKER_CORPUS
    _WORKER_CORPUS = corpus


def _worker_build(item: CorpusItem) -> None:
    """Synthesise ``item`` and write its clip file into the worker's corpus cache (unless it is there now)."""
    assert _WORKER_CORPUS is not None
    if not _WORKER_CORPUS.is_cached(item):
        _WORKER_CORPUS._synthesise_and_store(item)


def _worker_synthesise(item: CorpusItem) -> bytes:
    """The clip file of ``item`` (:func:`write_clip_file`'s bytes), from the worker's corpus."""
    assert _WORKER_CORPUS is not None
    return clip_file_bytes(_WORKER_CORPUS.synthesise(item))


def chatter_corpus(spec: CorpusSpec, share: float, cache_dir: str | os.PathLike | None = None) -> Corpus:
    """The chatter a training run with ``share`` of chatter draws from: the ``train`` chatter sentences
    (:func:`navir_avsr.lang.chatter.chatter`) said by ``spec``'s training voices, each saying enough of
    them that the chatter is about ``share`` of their clips (at least one each), cached as its own
    corpus (``chatter-<fingerprint>``).

    Raises:
        ValueError: ``share`` not in (0, 1).
    """
    from navir_avsr.lang.chatter import chatter, chatter_grammar

    if not 0.0 < share < 1.0:
        raise ValueError(f"share must lie in (0, 1), got {share}")
    said = spec.train_sentences or len(NAVIR.sentences)
    per_speaker = max(1, math.ceil(said * share / (1.0 - share)))
    return Corpus(replace(spec, name="chatter", train_sentences=per_speaker), cache_dir,
                  grammar=chatter_grammar(chatter("train")))
