"""Noise from recorded sound files: any WAV file or folder of WAVs.

Files are decoded through :func:`navir_avsr.media.read_audio` (down-mixed to
mono, resampled with soxr to the requested rate) the first time they are
drawn, and kept in a bounded in-memory cache. Each draw picks a file at random
and a random excerpt of it, looping the file when it is shorter than the
request.

Bad files: a missing path or a folder without WAVs raises ``ValueError`` at
construction. Every file is also checked then (:func:`check_noise_file`): one
that is unreadable (e.g. truncated in its header), shorter than
:data:`MIN_NOISE_SECONDS`, holding NaN or infinite samples, or silent raises
:class:`~navir_avsr.speech.noise.base.NoiseError` (a ``ValueError``) naming it,
so a command fails before any work rather than on its first draw. A file that
changes on disk afterwards can still fail when first decoded, with
:class:`~navir_avsr.media.MediaError` (a ``ValueError``). A file truncated
inside its sample data is used as far as it goes (libsndfile reads the samples
that are there).
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from navir_avsr.media.io import MediaError, read_audio

from .base import NoiseError, check_request

__all__ = ["FileNoise", "AudioCache", "find_wavs", "excerpt", "check_noise_file", "MIN_NOISE_SECONDS"]

# Below this mean power (RMS 1e-7, about -140 dBFS) a file or excerpt counts as silent.
_SILENT_POWER = 1e-14

#: A noise file shorter than this is refused: looped over a clip, a few milliseconds are a buzz, not noise.
MIN_NOISE_SECONDS: float = 0.02

# Files check_noise_file found usable, by (path, size, mtime): each is read once a process, however
# often a source is built (the command's up-front check, then the env and each worker).
_USABLE: set[tuple[str, int, int]] = set()


def find_wavs(path: str | os.PathLike) -> list[Path]:
    """``path`` itself if it is a file, else every ``*.wav`` below it (recursively, sorted)."""
    p = Path(path).expanduser()
    if p.is_file():
        return [p]
    if p.is_dir():
        return sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() == ".wav")
    raise ValueError(f"{p}: no such noise file or folder")


def check_noise_file(path: str | os.PathLike) -> None:
    """Return if ``path`` holds usable noise, else raise :class:`NoiseError` naming it and why.

    Usable: readable by libsndfile, at least :data:`MIN_NOISE_SECONDS` long,
    every sample finite, and not silent (mean power of the mono down-mix at or
    above the threshold every draw applies, about -140 dBFS). The whole file is
    read, in blocks (nothing is kept), once per process for an unchanged file.
    """
    import soundfile as sf

    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise NoiseError(f"{p}: no such noise file ({exc.strerror})") from None
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if key in _USABLE:
        return
    n, energy = 0, 0.0
    try:
        with sf.SoundFile(str(p)) as f:
            rate = f.samplerate
            for block in f.blocks(blocksize=1 << 16, dtype="float64", always_2d=True):
                if not np.all(np.isfinite(block)):
                    raise NoiseError(f"{p}: noise file holds NaN or infinite samples")
                mono = block.mean(axis=1)
                energy += float(np.dot(mono, mono))
                n += mono.size
    except NoiseError:
        raise
    except Exception as exc:  # libsndfile raises its own error types
        raise NoiseError(f"{p}: unreadable noise file ({exc})") from exc
    if n < MIN_NOISE_SECONDS * rate:
        raise NoiseError(f"{p}: noise file is too short ({n} samples, {n / rate:.3g} s; "
                         f"at least {MIN_NOISE_SECONDS:g} s needed)")
    if energy / n < _SILENT_POWER:
        raise NoiseError(f"{p}: noise file is silent (mean power below about -140 dBFS)")
    _USABLE.add(key)


class AudioCache:
    """Decoded audio by (path, sample rate), least recently used dropped first.

    Args:
        max_bytes: memory bound; UrbanSound8K's machinery classes at 16 kHz are
            about 0.9 GB decoded, so the default keeps roughly half of them.
    """

    def __init__(self, max_bytes: int = 512 * 2**20) -> None:
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict[tuple[str, int], np.ndarray] = OrderedDict()
        self._bytes = 0

    def get(self, path: Path, sample_rate: int) -> np.ndarray:
        """The file's audio at ``sample_rate``; raises ``MediaError`` if unusable or silent."""
        key = (str(path), int(sample_rate))
        audio = self._items.get(key)
        if audio is not None:
            self._items.move_to_end(key)
            return audio
        # A noise file cut inside its data still holds noise: use what is there (module docstring).
        audio = read_audio(path, sample_rate=sample_rate, allow_truncated=True)
        if audio.size == 0:
            # read_audio rejects empty files; resampling a one-sample file can still give none.
            raise MediaError(f"{path}: too short to use as noise")
        if float(np.mean(np.square(audio, dtype=np.float64))) < _SILENT_POWER:
            raise MediaError(f"{path}: noise file is silent")
        self._items[key] = audio
        self._bytes += audio.nbytes
        while self._bytes > self.max_bytes and len(self._items) > 1:
            _, old = self._items.popitem(last=False)
            self._bytes -= old.nbytes
        return audio

    def __len__(self) -> int:
        return len(self._items)


def excerpt(audio: np.ndarray, n_samples: int, rng: np.random.Generator, *, source: str = "noise") -> np.ndarray:
    """A random ``n_samples`` excerpt of ``audio``, looping it when it is shorter.

    A few offsets are tried so that a silent stretch (a pause in a recording)
    does not become a silent excerpt; if all are silent, raises ``MediaError``.
    """
    for _ in range(8):
        start = int(rng.integers(audio.size))
        idx = (start + np.arange(n_samples)) % audio.size
        out = audio[idx]
        if float(np.mean(np.square(out, dtype=np.float64))) >= _SILENT_POWER:
            return out.astype(np.float32, copy=False)
    raise MediaError(f"{source}: every excerpt of {n_samples} samples tried was silent")


class FileNoise:
    """Noise excerpts from one WAV file, a folder of WAVs (recursive), or a list of either.

    Args:
        paths: a path or a sequence of paths.
        name: the name recorded in clips; by default the file's or folder's stem.
        cache: share one :class:`AudioCache` between sources, or get a private one.

    Raises:
        ValueError: a path that does not exist, or no WAV file found.
        NoiseError: a file that holds no usable noise (:func:`check_noise_file`).
    """

    def __init__(self, paths: str | os.PathLike | Sequence[str | os.PathLike], name: str | None = None,
                 cache: AudioCache | None = None) -> None:
        items: Iterable = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
        files: list[Path] = []
        for p in items:
            files.extend(find_wavs(p))
        if not files:
            raise ValueError(f"no WAV files found in {', '.join(map(str, items)) or '(no paths given)'}")
        for f in files:
            check_noise_file(f)
        self.files = files
        first = Path(next(iter(items)))
        self.name = name or first.expanduser().resolve().stem or "file"
        self.cache = cache or AudioCache()

    def sample(self, n_samples: int, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
        """A random excerpt of a random file, resampled to ``sample_rate``."""
        check_request(n_samples, sample_rate)
        path = self.files[int(rng.integers(len(self.files)))]
        return excerpt(self.cache.get(path, sample_rate), int(n_samples), rng, source=str(path))

    def load_all(self, sample_rate: int) -> None:
        """Decode every file now (surfaces bad files up front instead of mid-run)."""
        for f in self.files:
            self.cache.get(f, sample_rate)

    def __repr__(self) -> str:
        return f"FileNoise({len(self.files)} files, name={self.name!r})"
