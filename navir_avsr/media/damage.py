"""Where a media file is broken: said in bytes, for the operator who has to find the bad copy.

FFmpeg refuses a damaged MP4 with one line, "Invalid data found when processing input",
whether the file was cut short, overwritten or is no MP4 at all. An MP4 (ISO base media
file: MP4, MOV, M4A) is a chain of boxes, each starting with its size and its four-letter
type, so walking the top-level chain tells where it breaks: a box that runs past the end of
the file (a copy or a recording that stopped part way), a size that cannot be, or a missing
index (the ``moov`` box: without it no frame or sample can be found, and navir's own writer,
:class:`~navir_avsr.media.mp4.Mp4Writer`, may put it after the media, so a file cut anywhere
loses it).
"""

from __future__ import annotations

import os
import struct

__all__ = ["mp4_damage"]

# The top-level box types an ISO base media file may start with (ftyp first is the rule; old QuickTime files
# may open with their media or index), so a file of other bytes is not mistaken for a broken MP4.
_FIRST_BOXES = (b"ftyp", b"moov", b"mdat", b"free", b"skip", b"wide")


def mp4_damage(path: str | os.PathLike) -> str | None:
    """Where the top-level box chain of the MP4 / MOV file ``path`` breaks, in words (byte offsets from 0), e.g.
    ``"cut short: the 'mdat' box (the media) at byte 40 runs to byte 129663, the file ends at byte 65966; no
    'moov' box (the index)"``.

    Returns None when the chain holds together from the first byte to the last with an index in it, and when the
    file is no MP4 (its first box is not one an MP4 starts with), or cannot be read: a caller then has only the
    decoder's own message to give.
    """
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            first = f.read(8)
            if len(first) < 8 or first[4:8] not in _FIRST_BOXES:
                return None
            return _walk(f, size)
    except OSError:
        return None


def _walk(f, size: int) -> str | None:
    problems: list[str] = []
    seen: set[bytes] = set()
    at = 0
    while at < size:
        f.seek(at)
        head = f.read(16)
        if len(head) < 8:
            problems.append(f"cut short: the file ends at byte {size}, inside the header of a box at byte {at}")
            break
        length, kind = struct.unpack(">I4s", head[:8])
        name = kind.decode("latin-1")
        if length == 1:  # a 64-bit size follows the type
            if len(head) < 16:
                problems.append(f"cut short: the file ends at byte {size}, inside the header of the '{name}' box "
                                f"at byte {at}")
                break
            length = struct.unpack(">Q", head[8:16])[0]
        elif length == 0:  # the box runs to the end of the file
            length = size - at
        if length < 8:
            problems.append(f"the '{name}' box at byte {at} gives an impossible size ({length} bytes): the bytes "
                            f"from there on are not an MP4's")
            break
        seen.add(kind)
        if at + length > size:
            what = {b"mdat": " (the media)", b"moov": " (the index)"}.get(kind, "")
            problems.append(f"cut short: the '{name}' box{what} at byte {at} runs to byte {at + length}, the file "
                            f"ends at byte {size} ({size - at} of its {length} bytes are there)")
            break
        at += length
    if b"moov" not in seen:
        problems.append("no 'moov' box (the index, without which no frame or sample can be found)")
    return "; ".join(problems) or None
