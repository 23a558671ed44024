"""Read the real GRID audio-visual corpus into :class:`~navir_avsr.media.clip.Clip` objects.

GRID (Cooke, Barker, Cunningham and Shao, 2006) holds 34 talkers (``s1`` .. ``s34``;
``s21`` has no video) x 1000 sentences of the grammar in :data:`navir_avsr.lang.grammar.GRID`,
e.g. "bin blue at f two now".  Each utterance is a 3 s, 25 fps MPEG-1 video, a WAV and
a word alignment, all named by the same *stem*.  The stem spells the sentence by
initials (``bbaf2n`` = bin blue at f two now), so one stem is one sentence, whoever says it.

Layout as GRID's archives unpack
--------------------------------
The Sheffield site (spandh.dcs.shef.ac.uk/gridcorpus/s1/...) and its Zenodo copy
(record 3625687) offer, per speaker (here s1)::

    video/s1.mpg_vcd.zip                -> s1/<stem>.mpg                 360x288 MPEG-1, 25 fps
    video/s1.mpg_6000.part1.tar (+part2) -> s1/video/mpg_6000/<stem>.mpg  720x576 MPEG-1, 25 fps
    audio/s1.tar (25 kHz)               -> s1/<stem>.wav
    the 50 kHz audio tar                -> s1_50kHz/<stem>.wav
    align/s1.tar                        -> align/<stem>.align            (no speaker folder!)
    Zenodo s1.zip                       -> s1/<stem>.mpg
    Zenodo audio_25k.zip                -> audio_25k/s1/<stem>.wav
    Zenodo alignments.zip               -> alignments/s1/<stem>.align

(The inner layout of the audio tars is taken from users' scripts, not from GRID's own
notes; the rules below do not depend on it, only on a speaker folder somewhere on the path.)

Because the alignment tar carries a bare ``align/`` folder, extract each one into a folder
named after its speaker, e.g. ``mkdir -p alignments/s1 && tar -xf s1.tar -C alignments/s1``
(giving ``alignments/s1/align/<stem>.align``) or ``tar -xf s1.tar -C s1``.  A typical root::

    ROOT/
      s1/bbaf2n.mpg ...
      s2/video/mpg_6000/bbaf2n.mpg ...
      audio_25k/s1/bbaf2n.wav ...          (or s1/bbaf2n.wav, or audio_50k/s2_50kHz/...)
      alignments/s1/align/bbaf2n.align ... (or alignments/s1/bbaf2n.align, s1/align/...)

Discovery rules (exactly these, nothing else)
---------------------------------------------
1. Every file under ``ROOT`` (recursively, following directory links) ending in ``.mpg``,
   ``.wav`` or ``.align`` (case-insensitive) is a candidate; its stem is the file name
   without that suffix.
2. Its *speaker* is the deepest folder on its path, relative to ``ROOT``, named ``s<N>``
   or ``s<N>_50kHz`` (N a positive integer; ``s01`` is read as ``s1``).  Other folder names
   (``video``, ``mpg_6000``, ``align``, ``audio_25k``, ``s1.mpg_6000.part1``...) are ignored.
3. A file with no speaker folder on its path (e.g. ``ROOT/align/bbaf2n.align`` from an
   alignment tar extracted in place) belongs to the only speaker when the corpus holds
   exactly one; with several it is ambiguous (stems repeat across speakers) and is
   reported in :attr:`GridCorpus.unassigned` and never used.
4. Per speaker, files pair by stem.  If a speaker has two files of one kind for a stem
   (both video archives, or 25 and 50 kHz audio), the one with the fewest folders below
   ``ROOT`` wins, ties broken by path order; so ``s1/<stem>.mpg`` beats
   ``s1/video/mpg_6000/<stem>.mpg`` and ``audio_25k`` beats ``audio_50k``.  The rule is the
   same for every stem, so a speaker never mixes sources.
5. An utterance needs all three files.  One with a missing file is skipped and listed in
   :attr:`GridCorpus.incomplete`, with one :class:`GridWarning` summarising the count
   (``strict=True`` raises :class:`GridLayoutError` instead).  The video-only LipNet setup
   therefore needs the audio archives too.

Lip crop
--------
:func:`navir_avsr.data.lipcrop.crop_lips` (shared with ``navir corpus import``).

Splits
------
:func:`unseen_speaker_split` holds out speakers 1, 2, 20 and 22 for test, as LipNet
(Assael et al., 2016) does; :func:`overlapped_split` keeps every speaker on both sides and
the sentences (stems) disjoint.

Training and evaluation
-----------------------
:class:`GridClipCorpus` is GRID as a :class:`navir_avsr.data.corpora.ClipCorpus`
(``--corpus grid:ROOT``): the GRID grammar, those two splits as the ``unseen`` and
``overlapped`` protocols, and lip crops made once and cached.
"""

from __future__ import annotations

import hashlib
import os
import random
import re
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Generic, TypeVar

from navir_avsr.errors import NavirError
from navir_avsr.lang.grammar import GRID, GrammarError
from navir_avsr.media.clip import Clip, read_align
from navir_avsr.media.io import MediaError, read_audio, read_video
from navir_avsr.media.spec import LIP_SHAPE, SAMPLE_RATE

from .lipcrop import crop_lips

__all__ = [
    "GridCorpus",
    "GridClipCorpus",
    "GridItem",
    "IncompleteItem",
    "GridLayoutError",
    "GridWarning",
    "GridSplit",
    "UNSEEN_TEST_SPEAKERS",
    "GRID_SPEAKERS",
    "load_clip",
    "iter_clips",
    "unseen_speaker_split",
    "overlapped_split",
    "speaker_id",
]

#: Every GRID talker that has video (s21's video was never released).
GRID_SPEAKERS: tuple[str, ...] = tuple(f"s{n}" for n in range(1, 35) if n != 21)
#: LipNet's unseen-speaker test talkers.
UNSEEN_TEST_SPEAKERS: tuple[str, ...] = ("s1", "s2", "s20", "s22")

_KINDS = {".mpg": "video", ".wav": "audio", ".align": "align"}
_SPEAKER_DIR = re.compile(r"^s0*([1-9][0-9]*)(?:_50khz)?$", re.IGNORECASE)
# One frame of slack: GRID aligns to 1/25 s frames, the decoders may drop a last one.
_LENGTH_SLACK_S = 0.04


class GridLayoutError(NavirError, ValueError):
    """A GRID root that is missing, empty, or lacks what was asked of it."""


class GridWarning(UserWarning):
    """Utterances or files skipped while reading a GRID root."""


def speaker_id(speaker: str | int) -> str:
    """Normalise ``1``, ``"1"``, ``"s1"``, ``"s01"`` or ``"s1_50kHz"`` to ``"s1"``.

    Raises:
        GridLayoutError: not a speaker name.
    """
    text = str(speaker).strip()
    m = _SPEAKER_DIR.match(text) or _SPEAKER_DIR.match(f"s{text}")
    if m is None:
        raise GridLayoutError(f"{speaker!r} is not a GRID speaker (expected s<N>, e.g. 's1')")
    return f"s{int(m.group(1))}"


def _speaker_number(speaker: str) -> int:
    return int(speaker[1:])


@dataclass(frozen=True)
class GridItem:
    """One GRID utterance: its speaker, stem and the three files that hold it."""

    speaker: str
    stem: str
    video: Path
    audio: Path
    align: Path

    @property
    def clip_id(self) -> str:
        """``<speaker>-<stem>``: unique in a corpus (a stem is a sentence, said by many speakers)."""
        return f"{self.speaker}-{self.stem}"

    @cached_property
    def sentence(self) -> str:
        """The words of the alignment (``sil``/``sp`` dropped), read once.

        Raises:
            MediaError: a malformed alignment line.
        """
        return " ".join(w.word for w in read_align(self.align))


@dataclass(frozen=True)
class IncompleteItem:
    """An utterance skipped for a missing file: which kinds are missing, which files exist."""

    speaker: str
    stem: str
    missing: tuple[str, ...]
    present: tuple[Path, ...]


class GridCorpus:
    """The utterances found under a GRID root (see the module docstring for the rules).

    Args:
        root: the folder the archives were extracted into.
        strict: raise on an incomplete utterance or an unassignable file instead of
            skipping it with a :class:`GridWarning`.

    Attributes:
        root: the root folder.
        incomplete: an :class:`IncompleteItem` for each skipped utterance.
        unassigned: files with no speaker folder in a multi-speaker root.

    Raises:
        GridLayoutError: the root is missing or not a folder, or holds no complete utterance.
    """

    def __init__(self, root: str | os.PathLike, *, strict: bool = False) -> None:
        self.root = Path(root)
        if not self.root.exists():
            raise GridLayoutError(f"{self.root}: GRID root does not exist")
        if not self.root.is_dir():
            raise GridLayoutError(f"{self.root}: GRID root is not a folder")
        self._items: dict[str, list[GridItem]] = {}
        self.incomplete: list[IncompleteItem] = []
        self.unassigned: list[Path] = []
        self._scan(strict)

    # -- discovery -------------------------------------------------------------
    def _scan(self, strict: bool) -> None:
        found: dict[tuple[str, str, str], list[Path]] = {}
        orphans: list[tuple[str, str, Path]] = []
        for dirpath, dirnames, filenames in os.walk(self.root, followlinks=True):
            dirnames.sort()
            rel = Path(dirpath).relative_to(self.root)
            speaker = None
            for part in rel.parts:  # the deepest match wins
                m = _SPEAKER_DIR.match(part)
                if m:
                    speaker = f"s{int(m.group(1))}"
            for name in sorted(filenames):
                stem, dot, ext = name.rpartition(".")
                kind = _KINDS.get(f".{ext.lower()}") if dot else None
                if kind is None or not stem:
                    continue
                path = Path(dirpath) / name
                if speaker is None:
                    orphans.append((kind, stem, path))
                else:
                    found.setdefault((speaker, stem, kind), []).append(path)

        speakers_seen = {s for s, _, _ in found}
        if orphans and len(speakers_seen) == 1:
            (only,) = speakers_seen
            for kind, stem, path in orphans:
                found.setdefault((only, stem, kind), []).append(path)
        elif orphans:
            self.unassigned = [p for _, _, p in orphans]

        def pick(paths: list[Path]) -> Path:
            return min(paths, key=lambda p: (len(p.relative_to(self.root).parts), str(p)))

        by_utt: dict[tuple[str, str], dict[str, Path]] = {}
        for (speaker, stem, kind), paths in found.items():
            by_utt.setdefault((speaker, stem), {})[kind] = pick(paths)
        for (speaker, stem), files in sorted(by_utt.items(), key=lambda kv: (_speaker_number(kv[0][0]), kv[0][1])):
            missing = tuple(k for k in ("video", "audio", "align") if k not in files)
            if missing:
                self.incomplete.append(IncompleteItem(speaker, stem, missing, tuple(files.values())))
                continue
            self._items.setdefault(speaker, []).append(
                GridItem(speaker, stem, files["video"], files["audio"], files["align"]))

        if strict and self.incomplete:
            first = self.incomplete[0]
            raise GridLayoutError(
                f"{self.root}: {len(self.incomplete)} incomplete utterance(s); first: {first.speaker}/{first.stem} "
                f"has {', '.join(map(str, first.present))} but no {' or '.join(first.missing)} file"
            )
        if strict and self.unassigned:
            raise GridLayoutError(
                f"{self.root}: {len(self.unassigned)} file(s) with no speaker folder in a multi-speaker root, "
                f"e.g. {self.unassigned[0]}; extract each speaker's archive into a folder named s<N>"
            )
        if not self._items:
            hint = (f" ({len(self.incomplete)} incomplete utterance(s), e.g. {self._describe(self.incomplete[0])})"
                    if self.incomplete else "")
            raise GridLayoutError(
                f"{self.root}: no complete GRID utterance (<stem>.mpg + <stem>.wav + <stem>.align under a "
                f"speaker folder s<N>) found{hint}; see navir_avsr.data.grid for the expected layout"
            )
        if self.incomplete:
            warnings.warn(
                f"{self.root}: skipped {len(self.incomplete)} incomplete utterance(s), e.g. "
                f"{self._describe(self.incomplete[0])} (see GridCorpus.incomplete)",
                GridWarning,
                stacklevel=3,
            )
        if self.unassigned:
            warnings.warn(
                f"{self.root}: ignored {len(self.unassigned)} file(s) with no speaker folder, e.g. "
                f"{self.unassigned[0]} (see GridCorpus.unassigned)",
                GridWarning,
                stacklevel=3,
            )

    @staticmethod
    def _describe(inc: IncompleteItem) -> str:
        return f"{inc.speaker}/{inc.stem} lacks its {' and '.join(inc.missing)} file"

    # -- queries ----------------------------------------------------------------
    @property
    def speakers(self) -> tuple[str, ...]:
        """Speakers with at least one complete utterance, in numeric order."""
        return tuple(sorted(self._items, key=_speaker_number))

    def items(self, speakers: Iterable[str | int] | str | int | None = None) -> list[GridItem]:
        """Complete utterances, ordered by speaker number then stem.

        Args:
            speakers: restrict to these (``"s1"``, ``1``...); ``None`` means all.

        Raises:
            GridLayoutError: a requested speaker has no complete utterance here (the
            message says what was found for it, e.g. WAVs and alignments but no videos).
        """
        if speakers is None:
            wanted = list(self.speakers)
        else:
            given = [speakers] if isinstance(speakers, (str, int)) else speakers
            wanted = list(dict.fromkeys(speaker_id(s) for s in given))
        out: list[GridItem] = []
        for s in wanted:
            if s not in self._items:
                raise GridLayoutError(self._why_missing(s))
            out.extend(self._items[s])
        return out

    def _why_missing(self, speaker: str) -> str:
        inc = [i for i in self.incomplete if i.speaker == speaker]
        if not inc:
            return f"{self.root}: no files for speaker {speaker}; speakers found: {', '.join(self.speakers)}"
        lacking: dict[str, int] = {}
        for i in inc:
            for kind in i.missing:
                lacking[kind] = lacking.get(kind, 0) + 1
        ext = {"video": ".mpg", "audio": ".wav", "align": ".align"}
        parts = ", ".join(f"{n} without {k} ({ext[k]})" for k, n in lacking.items())
        no_videos = " (no videos at all)" if lacking.get("video") == len(inc) else ""
        return f"{self.root}: speaker {speaker} has no complete utterance{no_videos}: {len(inc)} stem(s) found, {parts}"

    def __len__(self) -> int:
        return sum(len(v) for v in self._items.values())

    def __repr__(self) -> str:
        return f"GridCorpus({str(self.root)!r}: {len(self)} utterances, speakers {', '.join(self.speakers)})"


# --- clips ------------------------------------------------------------------------
def load_clip(
    item: GridItem,
    *,
    sample_rate: int = SAMPLE_RATE,
    size: tuple[int, int] = LIP_SHAPE,
    detect_every: int = 5,
) -> Clip:
    """Read one GRID utterance as a :class:`Clip` with lip-region frames.

    The audio is read, down-mixed and resampled to ``sample_rate``; the alignment gives
    the words (``sil``/``sp`` dropped) in seconds, and the sentence is checked against the
    GRID grammar; the video's lips are cropped by :func:`crop_lips` to ``size`` (H, W).
    ``clip.meta`` records the source files and how the lips were found.

    Raises:
        MediaError: a file is missing, unreadable, or shorter than its alignment
            (a truncated video or WAV), naming the file.
        GrammarError: the alignment's words are not a GRID sentence, naming the file and word.
    """
    words = tuple(read_align(item.align))
    sentence = " ".join(w.word for w in words)
    try:
        GRID.validate(sentence)
    except GrammarError as exc:
        raise GrammarError(f"{item.align}: {exc}") from exc
    last_end = max((w.end for w in words), default=0.0)

    # A WAV cut inside its data is judged by the alignment below (refused only when it cuts a word).
    audio = read_audio(item.audio, sample_rate=sample_rate, allow_truncated=True)
    if audio.size / sample_rate + _LENGTH_SLACK_S < last_end:
        raise MediaError(
            f"{item.audio}: audio lasts {audio.size / sample_rate:.2f} s but {item.align.name} "
            f"runs to {last_end:.2f} s (truncated file?)"
        )
    raw, fps = read_video(item.video, gray=True)
    if len(raw) / fps + _LENGTH_SLACK_S < last_end:
        raise MediaError(
            f"{item.video}: video holds {len(raw)} frames ({len(raw) / fps:.2f} s at {fps:g} fps) but "
            f"{item.align.name} runs to {last_end:.2f} s (truncated file?)"
        )
    frames, crop = crop_lips(raw, size=size, detect_every=detect_every)
    meta = {
        "corpus": "grid",
        "stem": item.stem,
        "video": str(item.video),
        "audio": str(item.audio),
        "align": str(item.align),
        "source_frame_size": [int(raw.shape[1]), int(raw.shape[2])],
        **crop,
    }
    return Clip(
        audio=audio,
        sample_rate=sample_rate,
        frames=frames,
        fps=float(fps),
        sentence=sentence,
        words=words,
        speaker=item.speaker,
        meta=meta,
    )


def iter_clips(
    root: str | os.PathLike | GridCorpus,
    speakers: Iterable[str | int] | str | int | None = None,
    *,
    progress: bool = False,
    skip_errors: bool = False,
    **kw: Any,
) -> Iterator[Clip]:
    """Yield :func:`load_clip` for every complete utterance of ``speakers`` under ``root``.

    Args:
        progress: show a tqdm progress bar.
        skip_errors: on a bad utterance (unreadable media, non-GRID alignment) warn with a
            :class:`GridWarning` and go on, instead of raising.
        **kw: passed to :func:`load_clip` (``sample_rate``, ``size``, ``detect_every``).
    """
    corpus = root if isinstance(root, GridCorpus) else GridCorpus(root)
    items = corpus.items(speakers)
    it: Iterable[GridItem] = items
    if progress:
        from tqdm import tqdm

        it = tqdm(items, desc="GRID", unit="clip")
    for item in it:
        try:
            yield load_clip(item, **kw)
        except (MediaError, GrammarError) as exc:
            if not skip_errors:
                raise
            warnings.warn(f"skipped {item.speaker}/{item.stem}: {exc}", GridWarning, stacklevel=2)


# --- splits -----------------------------------------------------------------------
_T = TypeVar("_T")


@dataclass(frozen=True)
class GridSplit(Generic[_T]):
    """A train/test partition."""

    train: list[_T]
    test: list[_T]


def unseen_speaker_split(items: Iterable[GridItem] | None = None) -> GridSplit[Any]:
    """LipNet's unseen-speaker split: speakers 1, 2, 20 and 22 test, all others train.

    Args:
        items: utterances to partition; ``None`` partitions the speaker ids of
            :data:`GRID_SPEAKERS` instead.

    Returns:
        a :class:`GridSplit` of items (or of speaker ids).
    """
    test = set(UNSEEN_TEST_SPEAKERS)
    if items is None:
        return GridSplit([s for s in GRID_SPEAKERS if s not in test], [s for s in GRID_SPEAKERS if s in test])
    items = list(items)
    return GridSplit([i for i in items if i.speaker not in test], [i for i in items if i.speaker in test])


def overlapped_split(items: Iterable[GridItem], seed: int = 0, *, test_fraction: float = 0.255) -> GridSplit[GridItem]:
    """Overlapped-speaker split: every speaker on both sides, no sentence on both.

    LipNet holds out 255 random utterances of each speaker's 1000.  Here the held-out
    share is drawn over *sentences* (stems, which spell the sentence), so a sentence
    said by several talkers lands wholly in train or wholly in test; with GRID's
    random sentences ``test_fraction=0.255`` gives about 255 test utterances per speaker.

    Args:
        seed: the same seed and items give the same split.
        test_fraction: share of distinct stems held out, in (0, 1).
    """
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must lie in (0, 1), got {test_fraction}")
    items = list(items)
    stems = sorted({i.stem for i in items})
    if len(stems) < 2:
        raise ValueError(f"an overlapped split needs at least 2 distinct sentences, got {len(stems)}")
    random.Random(seed).shuffle(stems)
    n_test = min(len(stems) - 1, max(1, round(test_fraction * len(stems))))
    test_stems = set(stems[:n_test])
    return GridSplit([i for i in items if i.stem not in test_stems], [i for i in items if i.stem in test_stems])


# --- GRID as a training / evaluation corpus ---------------------------------------------
#: Bumped when :func:`load_clip` changes what a cached GRID clip holds.
GRID_CLIP_FORMAT = 1


class GridClipCorpus:
    """GRID as a :class:`navir_avsr.data.corpora.ClipCorpus`: grammar, LipNet splits, cached lip crops.

    ``items(split, protocol)``: the ``unseen`` protocol is :func:`unseen_speaker_split`
    (test: s1, s2, s20, s22; train: every other speaker found), ``overlapped`` is
    :func:`overlapped_split` with ``seed`` (every speaker on both sides, about 255 of each
    speaker's 1000 utterances held out, no sentence on both sides); ``all`` is everything.

    ``load(item)`` runs :func:`load_clip` once per utterance and caches the clip under
    ``<cache>/grid/<root hash>/clips/<speaker>-<stem>.npz`` (atomic writes); a clip is read
    from the source again when one of its three files changes size or modification time.

    Args:
        root: the GRID root (or a :class:`GridCorpus`).
        cache_dir: cache root (default ``$NAVIR_CACHE`` or ``~/.cache/navir``).
        seed: the overlapped split's seed.
        sample_rate, size: the clips' audio rate and lip frame size (H, W).

    Raises:
        GridLayoutError: see :class:`GridCorpus`.
    """

    def __init__(self, root: str | os.PathLike | GridCorpus, *, cache_dir: str | os.PathLike | None = None,
                 seed: int = 0, sample_rate: int = SAMPLE_RATE, size: tuple[int, int] = LIP_SHAPE) -> None:
        from navir_avsr.runtime.cache import default_cache_dir

        self.corpus = root if isinstance(root, GridCorpus) else GridCorpus(root)
        self.root = self.corpus.root
        self.grammar = GRID
        self.seed = int(seed)
        self.sample_rate, self.size = int(sample_rate), (int(size[0]), int(size[1]))
        key = f"{self.root.resolve()}|{self.sample_rate}|{self.size}|{GRID_CLIP_FORMAT}".encode()
        self.clip_dir = (Path(cache_dir or default_cache_dir()) / "grid" / hashlib.sha1(key).hexdigest()[:10]
                         / "clips")

    @property
    def speakers(self) -> tuple[str, ...]:
        return self.corpus.speakers

    @cached_property
    def _overlapped(self) -> GridSplit[GridItem]:
        return overlapped_split(self.corpus.items(), self.seed)

    def items(self, split: str = "train", protocol: str = "unseen") -> list[GridItem]:
        """The utterances of one split, by speaker number then stem (see the class docstring)."""
        from .corpus import resolve_split

        split, protocol = resolve_split(split, protocol)
        if split == "all":
            return self.corpus.items()
        parts = unseen_speaker_split(self.corpus.items()) if protocol == "unseen" else self._overlapped
        return list(parts.train if split == "train" else parts.test)

    def speaker_of(self, item: GridItem) -> str:
        return item.speaker

    def load(self, item: GridItem) -> Clip:
        """The clip of ``item`` (cached; see the class docstring).

        Raises:
            MediaError, GrammarError: as :func:`load_clip`.
        """
        from .corpus import read_clip_file, write_clip_file

        path = self.clip_dir / f"{item.clip_id}.npz"
        stat = _source_stat(item)
        if path.is_file():
            try:
                clip = read_clip_file(path)
                if clip.meta.get("source_stat") == stat:
                    return clip
            except Exception:  # a damaged cache file is rebuilt, never served
                pass
        clip = load_clip(item, sample_rate=self.sample_rate, size=self.size)
        clip.meta["source_stat"] = stat
        self.clip_dir.mkdir(parents=True, exist_ok=True)
        write_clip_file(path, clip)
        return clip

    def __len__(self) -> int:
        return len(self.corpus)

    def __repr__(self) -> str:
        return f"GridClipCorpus({str(self.root)!r}: {len(self)} utterances)"


def _source_stat(item: GridItem) -> list[list[int]]:
    out = []
    for p in (item.video, item.audio, item.align):
        st = os.stat(p)
        out.append([int(st.st_size), int(st.st_mtime_ns)])
    return out
