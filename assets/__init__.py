"""navir model assets (MJCF files).

Installed, this folder is the package ``navir_assets``; in a source checkout it
is the top-level package ``assets``. Either way, locate files with
:func:`path`, which resolves relative to this file and so works in both.
"""

from __future__ import annotations

import pathlib

_ROOT = pathlib.Path(__file__).resolve().parent


def path(*parts: str) -> pathlib.Path:
    """Absolute path of an asset file, e.g. ``path("xarm6", "xarm6.xml")``.

    Raises:
        FileNotFoundError: if the asset does not exist.
    """
    p = _ROOT.joinpath(*parts)
    if not p.exists():
        raise FileNotFoundError(f"no asset {'/'.join(parts)!r} under {_ROOT}")
    return p
