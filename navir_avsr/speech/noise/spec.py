"""Turning a user's noise spec (a class name, ``"machinery"`` or a path) into a source."""

from __future__ import annotations

import os
from pathlib import Path

from .base import NOISE_CLASSES, NoiseSource, check_split
from .files import FileNoise, find_wavs
from .procedural import MachineryNoise, ProceduralNoise
from .speech_like import COLOURS, BabbleNoise, ColouredNoise
from .urbansound import METADATA, UrbanSound8K

__all__ = ["noise_source", "NOISE_NAMES"]

#: Names :func:`noise_source` accepts besides paths.
NOISE_NAMES: tuple[str, ...] = NOISE_CLASSES + ("machinery", "babble") + tuple(COLOURS)


def _choices() -> str:
    return f"expected one of {', '.join(NOISE_NAMES)}, a WAV file, a folder of WAVs, or an UrbanSound8K folder"


def noise_source(spec: str | os.PathLike, split: str = "train") -> NoiseSource:
    """The noise source a spec names.

    Args:
        spec: a class of :data:`NOISE_CLASSES` or ``"machinery"`` (procedural);
            ``"babble"`` (:class:`BabbleNoise`, synthetic talkers); ``"white"`` or
            ``"pink"`` (:class:`ColouredNoise`);
            a folder holding ``metadata/UrbanSound8K.csv`` (:class:`UrbanSound8K`,
            fold 1 for ``"test"``); a WAV file or a folder of WAVs
            (:class:`FileNoise`; user files have no split, so ``split`` only
            applies to the other kinds).
        split: ``"train"`` or ``"test"``.

    Raises:
        ValueError: an unknown name, a missing path, a folder without WAVs, or
            a WAV whose header cannot be read; the message names the spec and
            the choices.
        NoiseError: a WAV file (given, or in a folder of WAVs) that holds no
            usable noise: silent, NaN or infinite samples, too short
            (:func:`~navir_avsr.speech.noise.files.check_noise_file`, which reads
            each such file once per process). UrbanSound8K slices are decoded
            only when drawn.
    """
    check_split(split)
    if isinstance(spec, os.PathLike):
        spec = os.fspath(spec)
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"noise spec {spec!r}: {_choices()}")
    if spec in NOISE_CLASSES:
        return ProceduralNoise(spec, split)
    if spec == "machinery":
        return MachineryNoise(split)
    if spec == "babble":
        return BabbleNoise(split)
    if spec in COLOURS:
        return ColouredNoise(spec, split)
    path = Path(spec).expanduser()
    if not path.exists():
        raise ValueError(f"unknown noise {spec!r} (no such name or path): {_choices()}")
    if path.is_dir() and (path / METADATA).is_file():
        try:
            return UrbanSound8K(path, split)
        except ValueError as exc:
            raise ValueError(f"noise {spec!r}: {exc}") from exc
    try:
        files = find_wavs(path)
    except ValueError as exc:
        raise ValueError(f"noise {spec!r}: {exc}; {_choices()}") from exc
    if not files:
        raise ValueError(f"noise {spec!r}: folder holds no WAV files; {_choices()}")
    if path.is_file():
        _check_header(path, spec)
    return FileNoise(files, name=path.resolve().stem)


def _check_header(path: Path, spec: str) -> None:
    """Fail now, not mid-corpus, when a single noise file cannot even be opened."""
    import soundfile as sf

    try:
        info = sf.info(str(path))
    except Exception as exc:  # libsndfile raises its own error types
        raise ValueError(f"noise {spec!r}: unreadable audio file ({exc}); {_choices()}") from exc
    if info.frames == 0:
        raise ValueError(f"noise {spec!r}: audio file holds no samples")
