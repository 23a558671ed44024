"""Where the shipped recognizers live, and the backends that run them, without importing torch.

Command lines and the policy tools check for a shipped model (or a backend
name) before they pay torch's import time, so these names sit apart from
:mod:`.recognizer`.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["SHIPPED", "BACKENDS", "ONEDNN_PRIMITIVE_CACHE_CAPACITY", "models_dir", "shipped_file", "shipped_models"]

#: Names of the models shipped inside the package (``navir_avsr/models/<name>.pt`` + ``.json`` card).
SHIPPED: tuple[str, ...] = ("av", "audio", "video")

#: What runs a recognizer's network (:meth:`navir_avsr.model.recognizer.Recognizer.load`): torch
#: (fake quantization), navir's integer path, or BrainChip's engine (the ``akida`` extra).
BACKENDS: tuple[str, ...] = ("torch", "integer", "akida")


#: oneDNN's primitive cache bound (``ONEDNN_PRIMITIVE_CACHE_CAPACITY``) in a process that loads a model
#: (:meth:`navir_avsr.model.recognizer.Recognizer.load` sets it unless it is set already).
#: torch makes one primitive per layer and input shape, and a clip's frame and window counts vary with its
#: length: the shipped av model (closed-loop backend) made 1757 distinct primitives on 2000 clips, about 24
#: per frame count seen, and a clip of at most 4 s has at most 100 frames. At oneDNN's default of 1024 the
#: cache evicts for good and its churn fragments the C heap: an av worker's RSS between two heap trims rose
#: 10 % over 700 episodes with its heap in use flat. 4096 holds them all (a few KB each): it fills and stops.
ONEDNN_PRIMITIVE_CACHE_CAPACITY = 4096


def models_dir() -> Path:
    """The package folder holding the shipped ``<name>.pt`` + ``<name>.json``."""
    return Path(__file__).resolve().parents[1] / "models"


def shipped_file(name: str) -> Path:
    """The ``.pt`` path of shipped model ``name`` (which may be absent if it was never trained)."""
    return models_dir() / f"{name}.pt"


def shipped_models() -> list[str]:
    """Shipped names whose weights are present."""
    return [n for n in SHIPPED if shipped_file(n).is_file()]
