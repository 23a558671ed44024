"""The operator: speaks the episode's command as a noisy audio-visual clip.

The clean clip of a (speaker, sentence) pair comes from a :class:`navir_avsr.data.corpus.Corpus`
cache (synthesised once, on first use, then read back from disk), and the clips used last are
kept in memory (:class:`ClipCache`, bounded in bytes), so resets stay fast.  Per episode, from the
episode's random generator (so the same seed gives the same clip): a speaker, the SNR, optionally a room of
the chosen RT60 (:func:`navir_avsr.speech.room.add_reverb`, on the clean speech),
the noise (:func:`navir_avsr.speech.noise.add_noise`), optionally a camera fault on
the lips (:func:`navir_avsr.speech.camera.degrade_clip`).  Without reverb or a camera
fault nothing extra is drawn, so those clips are the ones earlier versions made.

Speaker pools: ``seen`` is the corpus's training-speaker pool, ``unseen`` its
held-out pool (whole accents and voice variants the recognizer never heard).
``speakers`` may instead be the path of a folder corpus of real recordings
(``navir corpus import``, :mod:`navir_avsr.data.folder`): each episode plays one of its
recordings of the sentence, or, where none was recorded, of another phrasing of
the same command (``info["sentence"]`` then says which); a command nobody recorded
raises ValueError, so record the commands the episodes will use (``navir corpus
record --count 183`` prompts the whole grammar).
Noise and rooms for ``unseen`` speakers come from the test seed family by default.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from navir_avsr.lang.grammar import parse
from navir_avsr.media.clip import Clip
from navir_avsr.media.spec import FPS, MAX_CLIP_SECONDS, SAMPLE_RATE

from .errors import EnvValueError

if TYPE_CHECKING:  # the corpus (speech synthesis, cv2) loads only when an Operator is built
    from navir_avsr.data.corpus import CorpusItem, CorpusSpec
    from navir_avsr.data.folder import FolderCorpus

__all__ = ["Operator", "Utterance", "ClipCache", "CLIP_CACHE_BYTES", "SPEAKER_SPLITS", "MAX_AUDIO_SAMPLES",
           "MAX_VIDEO_FRAMES", "SnrSpec"]

SPEAKER_SPLITS = ("seen", "unseen")
SnrSpec = float | tuple[float, float] | None


MAX_AUDIO_SAMPLES = int(round(MAX_CLIP_SECONDS * SAMPLE_RATE))
MAX_VIDEO_FRAMES = int(math.ceil(MAX_CLIP_SECONDS * FPS))

#: Default bound of an operator's in-memory clean clips (:class:`ClipCache`), in bytes of arrays.
#: A miss only reads the clip's ``.npz`` back from the corpus cache (about 1.6 ms, against 60-100 ms
#: an episode), so the bound buys little speed and costs memory in every process that runs an env:
#: 32 MiB holds about 110 synthesised clips (290 KB on average) and fills in the first ~120 episodes
#: of a process, where the old 512-clip bound held ~150 MB and took ~650 episodes to fill.
CLIP_CACHE_BYTES = 32 * 2**20


class ClipCache:
    """Clips by id, least recently used dropped first, never more than ``max_bytes`` of arrays in all.

    A clip's size is its audio's and its frames' ``nbytes``. A clip larger than the whole bound is
    returned but not kept; ``max_bytes`` 0 keeps nothing. ``evictions`` counts the clips dropped to
    stay within the bound, so a reader can tell that the cache is full (it is once that is > 0).

    Raises:
        EnvValueError: ``max_bytes`` is not an integer >= 0.
    """

    def __init__(self, max_bytes: int = CLIP_CACHE_BYTES) -> None:
        if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes < 0:
            raise EnvValueError(f"max_bytes must be an integer >= 0, got {max_bytes!r}")
        self.max_bytes = max_bytes
        self.evictions = 0
        self._items: OrderedDict[str, Clip] = OrderedDict()
        self._bytes = 0

    @staticmethod
    def size_of(clip: Clip) -> int:
        """The bytes ``clip`` counts for: its audio's and frames' ``nbytes``."""
        return int(clip.audio.nbytes) + int(clip.frames.nbytes)

    def get(self, key: str, load: Callable[[], Clip]) -> Clip:
        """The clip kept under ``key`` (now the most recently used), else ``load()``, kept if it fits."""
        clip = self._items.get(key)
        if clip is not None:
            self._items.move_to_end(key)
            return clip
        clip = load()
        self._items[key] = clip
        self._bytes += self.size_of(clip)
        while self._bytes > self.max_bytes:
            _, old = self._items.popitem(last=False)
            self._bytes -= self.size_of(old)
            self.evictions += 1
        return clip

    @property
    def nbytes(self) -> int:
        """Bytes of the clips held now (at most ``max_bytes``)."""
        return self._bytes

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key: object) -> bool:
        return key in self._items


@dataclass(frozen=True)
class Utterance:
    """What the operator said this episode: the noisy clip and where it came from."""

    clip: Clip
    speaker: str
    noise: str | None
    snr_db: float | None
    reverb: float | None = None
    video_degrade: str | None = None


class Operator:
    """Speaks commands for the environment.

    Args:
        speakers: ``seen``, ``unseen``, or the path of a folder corpus of recordings (see the module
            docstring; their noise comes from the test seed family by default).
        noise: a name of :data:`navir_avsr.speech.noise.NOISE_NAMES` (``machinery`` is a mix of the
            machinery classes, ``babble`` synthetic talkers), or a path (WAV file, folder, UrbanSound8K root).
        snr_db: a fixed SNR in dB, a ``(low, high)`` range drawn uniformly per episode, or None for clean.
        reverb: RT60 in seconds of a room drawn per episode and applied to the clean speech before
            the noise (:data:`navir_avsr.speech.room.RT60_RANGE`), or None for dry speech.
        video_degrade: a camera fault of :data:`navir_avsr.speech.camera.DEGRADATIONS` applied to the
            lip frames per episode, or None.
        noise_split: noise and room seed family (``train``/``test``); default ``test`` for unseen speakers.
        corpus_spec: the corpus whose speakers and cache are used.
        cache_dir: corpus cache root (default ``$NAVIR_CACHE`` or ``~/.cache/navir``).
        memory_bytes: bound of the clean clips kept in memory (:attr:`clip_cache`), in bytes;
            default :data:`CLIP_CACHE_BYTES`, 0 keeps none.

    Raises:
        ValueError: an unknown speaker split, noise spec (checked even when ``snr_db`` is None), camera
            fault, a malformed SNR or a bad RT60 (:class:`~navir_avsr.speech.room.RoomError`), before any
            synthesis.
    """

    def __init__(
        self,
        speakers: str = "unseen",
        noise: str = "machinery",
        snr_db: SnrSpec = None,
        *,
        reverb: float | None = None,
        video_degrade: str | None = None,
        noise_split: str | None = None,
        corpus_spec: CorpusSpec | None = None,
        cache_dir: str | None = None,
        memory_bytes: int = CLIP_CACHE_BYTES,
    ):
        from navir_avsr.data.corpus import Corpus
        from navir_avsr.speech.camera import check_degradation
        from navir_avsr.speech.noise import noise_source
        from navir_avsr.speech.room import check_rt60

        self.recordings = None
        if isinstance(speakers, os.PathLike) or (isinstance(speakers, str) and speakers not in SPEAKER_SPLITS
                                                 and os.path.isdir(speakers)):
            self.recordings = _open_recordings(speakers)
            speakers = os.fspath(speakers)
        elif speakers not in SPEAKER_SPLITS:
            raise EnvValueError(f"unknown speakers {speakers!r}; expected one of {SPEAKER_SPLITS} or the path of a "
                             f"folder corpus (navir corpus import)")
        self.snr_range = _check_snr(snr_db)
        self.reverb = None if reverb is None else check_rt60(reverb)
        self.video_degrade = None if video_degrade is None else check_degradation(video_degrade)
        self.speakers = speakers
        self.corpus = Corpus(corpus_spec, cache_dir=cache_dir)
        if (self.corpus.spec.sample_rate, self.corpus.spec.fps) != (SAMPLE_RATE, FPS):
            raise EnvValueError(f"the operator's observation sizes assume {SAMPLE_RATE} Hz audio and {FPS:g} fps video")
        self.noise_split = noise_split or ("train" if speakers == "seen" else "test")
        self.noise_name = noise
        # Resolve the noise now, so a bad path fails at construction, not mid-episode; for clean speech
        # too, so a bad name fails with the same message whether or not an SNR is given.
        source = noise_source(noise, split=self.noise_split)
        self.noise = None if self.snr_range is None else source
        self._pool = "unseen" if speakers == "unseen" else "train"
        #: The clean clips used last, read back by id instead of from disk (bounded: :class:`ClipCache`).
        self.clip_cache = ClipCache(memory_bytes)

    @property
    def n_speakers(self) -> int:
        if self.recordings is not None:
            return len(self.recordings.corpus.speakers)
        return len(self.corpus.speakers[self._pool])

    def item(self, sentence: str, speaker_index: int) -> CorpusItem:
        return self.corpus.item(self._pool, speaker_index, sentence)

    def clean_clip(self, sentence: str, speaker_index: int) -> Clip:
        """The clean clip of ``sentence`` by speaker ``speaker_index`` of the pool (cached)."""
        return self._remembered(self.item(sentence, speaker_index), self.corpus)

    def _remembered(self, item, corpus) -> Clip:
        """``corpus.load(item)``, through :attr:`clip_cache`."""
        return self.clip_cache.get(item.clip_id, lambda: corpus.load(item))

    def say(self, sentence: str, rng: np.random.Generator) -> Utterance:
        """Draw a speaker, a room, an SNR and a camera fault from ``rng`` and return the clip of ``sentence``.

        Order: the speaker, then the SNR, then the room (on the clean speech), the noise,
        the camera fault; a condition that is off draws nothing, so a dry run's speaker
        and SNR are those of the same seed with reverb.
        """
        from navir_avsr.speech.camera import degrade_clip
        from navir_avsr.speech.noise import add_noise
        from navir_avsr.speech.room import add_reverb

        if self.recordings is not None:
            clip = self.recorded_clip(sentence, rng)
        else:
            speaker_index = int(rng.integers(self.n_speakers))
            clip = self.clean_clip(sentence, speaker_index)
        snr = None
        if self.snr_range is not None:
            lo, hi = self.snr_range
            snr = lo if lo == hi else float(rng.uniform(lo, hi))
        clip = add_reverb(clip, self.reverb, rng, split=self.noise_split)
        if snr is not None:
            clip = add_noise(clip, self.noise, snr, rng)
        clip = degrade_clip(clip, self.video_degrade, rng)
        return Utterance(clip, clip.speaker, clip.noise, snr, self.reverb, self.video_degrade)

    def __call__(self, sentence: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, dict]:
        """The env's clip-source interface: ``(audio, frames, info)`` for ``sentence``.

        ``info`` holds ``speaker``, ``noise``, ``snr_db``, ``reverb`` (RT60 s or None) and
        ``video_degrade`` (a camera fault or None).
        """
        u = self.say(sentence, rng)
        meta = {"speaker": u.speaker, "noise": u.noise, "snr_db": u.snr_db, "reverb": u.reverb,
                "video_degrade": u.video_degrade}
        if self.recordings is not None:
            meta["sentence"] = u.clip.sentence  # the phrasing the recording says
        return u.clip.audio, u.clip.frames, meta

    def recorded_clip(self, sentence: str, rng: np.random.Generator) -> Clip:
        """One recording of ``sentence`` (else of a phrasing of its command), drawn with ``rng`` (cached).

        Raises:
            ValueError: no recording says that command.
        """
        rec = self.recordings
        items = rec.by_sentence.get(sentence) or rec.by_command.get(parse(sentence), [])
        if not items:
            raise EnvValueError(f"the recordings in {rec.corpus.root} hold no phrasing of {sentence!r} "
                             f"({parse(sentence)}); record it with navir corpus record and import again")
        return self._remembered(items[int(rng.integers(len(items)))], rec.corpus)


@dataclass(frozen=True)
class _Recordings:
    corpus: FolderCorpus
    by_sentence: dict
    by_command: dict


def _open_recordings(path) -> _Recordings:
    """A folder corpus of NAVIR recordings with lip video at the observation's rates, indexed for ``say``."""
    from navir_avsr.data.folder import FolderCorpus
    from navir_avsr.lang.grammar import NAVIR

    corpus = FolderCorpus(path, needs_video=True)  # CorpusError is a ValueError
    if corpus.grammar is not NAVIR:
        raise EnvValueError(f"{path}: the operator speaks NAVIR commands; these recordings are {corpus.grammar.name}")
    meta = corpus.meta
    if (meta.get("sample_rate"), float(meta.get("fps", 0))) != (SAMPLE_RATE, FPS):
        raise EnvValueError(f"{path}: recordings at {meta.get('sample_rate')} Hz / {meta.get('fps')} fps; the "
                         f"observation needs {SAMPLE_RATE} Hz / {FPS:g} fps (import them with navir corpus import)")
    by_sentence: dict = {}
    by_command: dict = {}
    for it in corpus.items("all"):
        by_sentence.setdefault(it.sentence, []).append(it)
        by_command.setdefault(parse(it.sentence), []).append(it)
    return _Recordings(corpus, by_sentence, by_command)


def _check_snr(snr_db: SnrSpec) -> tuple[float, float] | None:
    if snr_db is None:
        return None
    if isinstance(snr_db, (int, float)):
        lo = hi = float(snr_db)
    elif isinstance(snr_db, Sequence) and len(snr_db) == 2:
        lo, hi = float(snr_db[0]), float(snr_db[1])
    else:
        raise EnvValueError(f"snr_db must be None, a number or a (low, high) pair, got {snr_db!r}")
    if math.isnan(lo) or math.isnan(hi) or lo > hi:
        raise EnvValueError(f"bad SNR range {snr_db!r}")
    if lo == math.inf:
        return None  # infinitely loud speech: clean
    if math.isinf(lo) or math.isinf(hi):
        raise EnvValueError(f"SNR must be finite (or +inf for clean), got {snr_db!r}")
    return lo, hi
