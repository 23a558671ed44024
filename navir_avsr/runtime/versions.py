"""The versions behind a result: the package's own, and what :func:`versions` records in results files."""

from __future__ import annotations

import importlib
import platform
from typing import Any

__all__ = ["__version__", "versions", "AVSR_VERSIONS"]

#: navir's version (the package's ``navir_avsr.__version__``; pyproject.toml states the same).
__version__ = "0.1.0"

#: What a recognizer's results files (evaluation, report, model card) record: ``versions()``.
AVSR_VERSIONS: tuple[str, ...] = ("navir_avsr", "torch", "numpy", "python")


def versions(*libraries: str, **extra: Any) -> dict[str, Any]:
    """The versions of the software behind a result, for its results file: one key per library, in order.

    The one home of every results file's ``versions`` (recognizer reports and cards,
    ``navir eval`` summaries, sweeps, policy cards); each records its own keys.

    Args:
        *libraries: the keys, in order (default :data:`AVSR_VERSIONS`): ``navir`` or
            ``navir_avsr`` (``navir_avsr.__version__``, under the key given), ``python``
            (``platform.python_version()``), or an importable module with a ``__version__``
            (``torch``, ``numpy``, ``mujoco``, ``gymnasium``, ``stable_baselines3``), imported
            only when asked for.
        **extra: entries recorded after the libraries, as given (e.g. the models behind a result).

    Raises:
        ImportError: a library that is not installed.
    """
    out: dict[str, Any] = {}
    for name in libraries or AVSR_VERSIONS:
        if name in ("navir", "navir_avsr"):
            out[name] = __version__
        elif name == "python":
            out[name] = platform.python_version()
        else:
            out[name] = importlib.import_module(name).__version__
    return {**out, **extra}
