"""Drawing on episode frames with OpenCV: caption banners and the lip-clip picture-in-picture.

Pure functions on RGB uint8 images (they draw into a copy), sized relative to
the frame so that 480 x 480 and larger videos look alike.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["Line", "WHITE", "GREEN", "RED", "GREY", "YELLOW", "banner", "picture_in_picture"]

Line = tuple[str, tuple[int, int, int]]  # text, RGB colour

WHITE = (245, 245, 245)
GREEN = (90, 230, 110)
RED = (255, 90, 80)
GREY = (190, 190, 190)
YELLOW = (255, 220, 90)

_FONT = 0  # cv2.FONT_HERSHEY_SIMPLEX, without importing cv2 at module import


def _fit(cv2, text: str, width: int, scale: float, thickness: int) -> list[tuple[str, float]]:
    """Shrink the font down to 75 % to fit one line, else wrap at spaces."""
    for s in (scale, scale * 0.875, scale * 0.75):
        if cv2.getTextSize(text, _FONT, s, thickness)[0][0] <= width:
            return [(text, s)]
    s = scale * 0.75
    lines, cur = [], ""
    for word in text.split():
        trial = f"{cur} {word}" if cur else word
        if cur and cv2.getTextSize(trial, _FONT, s, thickness)[0][0] > width:
            lines.append((cur, s))
            cur = "  " + word  # indent continuation lines
        else:
            cur = trial
    lines.append((cur, s))
    return lines


def banner(img: np.ndarray, lines: Sequence[Line], *, where: str = "top",
           alpha: float = 0.62) -> tuple[np.ndarray, int]:
    """Draw ``lines`` on a translucent dark strip at the top or bottom; returns the new image and the strip height.

    The strip is sized to its (possibly wrapped) lines, so what it covers of the scene is
    the least the captions need.
    """
    import cv2

    if not lines:
        return img, 0
    out = img.copy()
    h, w = out.shape[:2]
    scale = 0.52 * w / 480
    thick = 1 if w < 720 else 2
    pad = max(4, int(6 * w / 480))
    rows: list[tuple[str, float, tuple[int, int, int]]] = []
    for text, colour in lines:
        rows += [(t, s, colour) for t, s in _fit(cv2, text, w - 2 * pad, scale, thick)]
    line_h = int(22 * w / 480)
    strip_h = line_h * len(rows) + 2 * pad  # room for descenders under the last line
    y0 = 0 if where == "top" else h - strip_h
    region = out[y0:y0 + strip_h]
    region[:] = (region.astype(np.float32) * (1 - alpha)).astype(np.uint8)
    for i, (text, s, colour) in enumerate(rows):
        y = y0 + pad + line_h * (i + 1) - int(6 * w / 480)
        cv2.putText(out, text, (pad, y), _FONT, s, (0, 0, 0), thick + 2, cv2.LINE_AA)  # outline for contrast
        cv2.putText(out, text, (pad, y), _FONT, s, colour, thick, cv2.LINE_AA)
    return out, strip_h


def picture_in_picture(img: np.ndarray, inset: np.ndarray, *, width_frac: float = 0.46, corner: str = "top-right",
                       margin: int | None = None, top: int = 0, label: str | None = None) -> np.ndarray:
    """Paste ``inset`` (grey ``(h, w)`` or RGB) scaled to ``width_frac`` of the frame width, with a border.

    Args:
        top: extra offset from the top edge (e.g. the caption banner's height).
        label: a small caption drawn under the inset.
    """
    import cv2

    out = img.copy()
    h, w = out.shape[:2]
    margin = int(8 * w / 480) if margin is None else margin
    src = np.asarray(inset)
    if src.ndim == 2:
        src = np.repeat(src[:, :, None], 3, axis=2)
    iw = max(8, int(w * width_frac))
    ih = max(4, int(round(iw * src.shape[0] / src.shape[1])))
    pic = cv2.resize(src.astype(np.uint8), (iw, ih), interpolation=cv2.INTER_LINEAR)
    x = w - iw - margin if corner.endswith("right") else margin
    y = top + margin if corner.startswith("top") else h - ih - margin
    out[y:y + ih, x:x + iw] = pic
    cv2.rectangle(out, (x - 2, y - 2), (x + iw + 1, y + ih + 1), (255, 255, 255), 2)
    if label:
        s = 0.42 * w / 480
        cv2.putText(out, label, (x, y + ih + int(16 * w / 480)), _FONT, s, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, label, (x, y + ih + int(16 * w / 480)), _FONT, s, WHITE, 1, cv2.LINE_AA)
    return out
