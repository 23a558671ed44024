"""Noise from a real UrbanSound8K folder, passed by path.

Expected layout (as distributed)::

    <root>/metadata/UrbanSound8K.csv   slice_file_name,fsID,start,end,salience,fold,classID,class
    <root>/audio/fold1/ ... fold10/    <slice_file_name>

The paper holds fold 1 out for testing: split ``"test"`` draws from fold 1
only, ``"train"`` from folds 2-10. Only the requested classes (by default the
four machinery classes) are used. Each draw picks a class uniformly, then a
slice of it uniformly, then a random excerpt (looped if the slice is shorter
than the request); slices are decoded on first use (stereo down-mixed, any
sample rate resampled) and cached in memory.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .base import NOISE_CLASSES, check_request, check_split
from .files import AudioCache, excerpt

__all__ = ["UrbanSound8K", "US8K_CLASSES", "METADATA", "TEST_FOLDS"]

#: All ten UrbanSound8K classes, by classID.
US8K_CLASSES: tuple[str, ...] = (
    "air_conditioner", "car_horn", "children_playing", "dog_bark", "drilling",
    "engine_idling", "gun_shot", "jackhammer", "siren", "street_music",
)
#: Where the metadata sits below the root.
METADATA = Path("metadata") / "UrbanSound8K.csv"
#: Folds held out for testing (the paper's choice).
TEST_FOLDS: frozenset[int] = frozenset({1})

_COLUMNS = ("slice_file_name", "fold", "class")


class UrbanSound8K:
    """Excerpts of real UrbanSound8K recordings of the given classes.

    Args:
        root: the folder holding ``metadata/`` and ``audio/``.
        split: ``"test"`` (fold 1) or ``"train"`` (folds 2-10).
        classes: UrbanSound8K class names to keep.
        cache: an :class:`AudioCache` to share, or a private one.

    Raises:
        ValueError: missing or malformed CSV, unknown class names, no rows for
            the split and classes, or audio files listed but missing.
    """

    name = "urbansound8k"

    def __init__(self, root: str | os.PathLike, split: str = "train",
                 classes: Sequence[str] = NOISE_CLASSES, cache: AudioCache | None = None) -> None:
        self.root = Path(root).expanduser()
        self.split = check_split(split)
        self.classes = tuple(classes)
        unknown = [c for c in self.classes if c not in US8K_CLASSES]
        if unknown or not self.classes:
            raise ValueError(f"unknown UrbanSound8K classes {unknown or '(none given)'}: "
                             f"expected some of {', '.join(US8K_CLASSES)}")
        csv_path = self.root / METADATA
        if not csv_path.is_file():
            raise ValueError(f"{self.root}: not an UrbanSound8K folder (no {METADATA})")
        self.by_class: dict[str, list[Path]] = {c: [] for c in self.classes}
        with open(csv_path, newline="") as fh:
            reader = csv.DictReader(fh)
            missing_cols = [c for c in _COLUMNS if c not in (reader.fieldnames or ())]
            if missing_cols:
                raise ValueError(f"{csv_path}: missing columns {missing_cols} (has {reader.fieldnames})")
            for line, row in enumerate(reader, 2):
                try:
                    fold = int(row["fold"])
                except (TypeError, ValueError):
                    raise ValueError(f"{csv_path}:{line}: bad fold {row['fold']!r}") from None
                if (fold in TEST_FOLDS) != (self.split == "test") or row["class"] not in self.by_class:
                    continue
                self.by_class[row["class"]].append(self.root / "audio" / f"fold{fold}" / row["slice_file_name"])
        empty = [c for c, files in self.by_class.items() if not files]
        if len(empty) == len(self.classes):
            raise ValueError(f"{csv_path}: no rows for split {self.split!r} and classes {', '.join(self.classes)}")
        # A class with no slices in this split is dropped rather than failing the whole source.
        self.by_class = {c: f for c, f in self.by_class.items() if f}
        absent = [f for files in self.by_class.values() for f in files if not f.is_file()]
        if absent:
            shown = ", ".join(str(p) for p in absent[:3])
            raise ValueError(f"{self.root}: {len(absent)} audio files listed in {METADATA} are missing, e.g. {shown}")
        self.cache = cache or AudioCache()

    @property
    def files(self) -> list[Path]:
        """Every slice this source draws from."""
        return [f for files in self.by_class.values() for f in files]

    def sample(self, n_samples: int, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
        """A random excerpt of a random slice of a uniformly chosen class."""
        check_request(n_samples, sample_rate)
        classes = list(self.by_class)
        files = self.by_class[classes[int(rng.integers(len(classes)))]]
        path = files[int(rng.integers(len(files)))]
        return excerpt(self.cache.get(path, sample_rate), int(n_samples), rng, source=str(path))

    def __repr__(self) -> str:
        counts = ", ".join(f"{c}={len(f)}" for c, f in self.by_class.items())
        return f"UrbanSound8K({str(self.root)!r}, split={self.split!r}: {counts})"
