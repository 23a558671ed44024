"""Where the shipped recognizers live, and the backends that run them, without importing torch.

Command lines and the policy tools check for a shipped model (or a backend
name) before they pay torch's import time, so these names sit apart from
:mod:`.recognizer`.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["SHIPPED", "BACKENDS", "models_dir", "shipped_file", "shipped_models"]

#: Names of the models shipped inside the package (``navir_avsr/models/<name>.pt`` + ``.json`` card).
SHIPPED: tuple[str, ...] = ("av", "audio", "video")

#: What runs a recognizer's network (:meth:`navir_avsr.model.recognizer.Recognizer.load`): torch
#: (fake quantization), navir's integer path, or BrainChip's engine (the ``akida`` extra).
BACKENDS: tuple[str, ...] = ("torch", "integer", "akida")


def models_dir() -> Path:
    """The package folder holding the shipped ``<name>.pt`` + ``<name>.json``."""
    return Path(__file__).resolve().parents[1] / "models"


def shipped_file(name: str) -> Path:
    """The ``.pt`` path of shipped model ``name`` (which may be absent if it was never trained)."""
    return models_dir() / f"{name}.pt"


def shipped_models() -> list[str]:
    """Shipped names whose weights are present."""
    return [n for n in SHIPPED if shipped_file(n).is_file()]
