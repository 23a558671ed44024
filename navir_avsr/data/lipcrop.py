"""The lip crop: find the face in grayscale video and cut the mouth region out at the lip shape.

Used by the GRID reader (:mod:`.grid`) and by ``navir corpus import`` (:mod:`.importer`), so a
user's face video is cropped exactly as GRID's is. OpenCV's Haar frontal-face cascade (shipped
in opencv-python-headless 4.x wheels, not in 5.x; hence the pin below 5) runs on every
``detect_every``-th frame; the median face size, the mouth as the lower-middle of the face box,
its centre interpolated and smoothed over time; a fixed crop of a centred talker's framing when
no face is found.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from navir_avsr.media.spec import LIP_SHAPE

__all__ = ["crop_lips", "crop_resize", "detect_faces", "is_lip_crop", "MOUTH_BOX", "FALLBACK_MOUTH",
           "LipCropWarning"]

#: The mouth inside a Haar face box (x, y, w, h), in fractions of the box: centre at
#: (0.5 w, 0.78 h) and width 0.56 w.  The frontal-face cascade's box runs from the
#: eyebrows to just above the chin, so the lips sit in its lowest quarter; 0.56 w spans
#: the mouth corners with margin for wide vowels.  The crop's height follows from the
#: output aspect (W:H = 2:1 by default, so 0.28 w), so lips are never stretched.
MOUTH_BOX: dict[str, float] = {"cx": 0.50, "cy": 0.78, "width": 0.56}
#: When no face is found: a fixed mouth crop in fractions of the frame.  GRID films one
#: talker centred, head and shoulders, so the mouth sits on the vertical mid-line a little
#: below the frame's centre.  Approximate; check ``meta["lip_crop"]``.
FALLBACK_MOUTH: dict[str, float] = {"cx": 0.50, "cy": 0.68, "width": 0.30}

_FACE_CASCADE = "haarcascade_frontalface_default.xml"


class LipCropWarning(UserWarning):
    """The face detector is unavailable, so lips fall back to the fixed crop."""


_detector_cache: dict[str, Any] = {}


def _face_cascade() -> Any | None:
    """OpenCV's frontal-face cascade, loaded once; None (with one warning) where the wheel lacks it."""
    if _FACE_CASCADE not in _detector_cache:
        import cv2

        path = os.path.join(getattr(getattr(cv2, "data", None), "haarcascades", ""), _FACE_CASCADE)
        det = cv2.CascadeClassifier(path) if os.path.isfile(path) else None
        if det is None or det.empty():
            det = None
            warnings.warn(
                f"OpenCV's Haar cascade {path!r} is missing (opencv-python-headless 5.x wheels no longer ship "
                f"the cascades; install a 4.x wheel); lips use the fixed fallback crop",
                LipCropWarning,
                stacklevel=4,
            )
        _detector_cache[_FACE_CASCADE] = det
    return _detector_cache[_FACE_CASCADE]


def is_lip_crop(shape: tuple[int, ...], size: tuple[int, int] = LIP_SHAPE) -> bool:
    """Whether frames of ``shape`` (H, W[, C]) are a lip crop already rather than a face: no larger
    than twice the crop ``size`` (H, W) on either side.  ``navir corpus import --video auto`` and the
    live cropper decide by it."""
    return shape[0] <= 2 * size[0] and shape[1] <= 2 * size[1]


def detect_faces(gray: np.ndarray) -> np.ndarray:
    """Face boxes ``(x, y, w, h)`` in one grayscale frame, largest first (OpenCV Haar cascade).

    Frames wider than 360 pixels (GRID's 720x576 archive) are halved until they are not:
    the cascade needs no more detail and runs about four times faster per halving.
    Returns no boxes where the cascade file is missing (see :func:`crop_lips`).
    """
    import cv2

    det = _face_cascade()
    if det is None:
        return np.zeros((0, 4), dtype=np.float64)
    scale = 1
    while gray.shape[1] // scale > 360:
        scale *= 2
    small = gray if scale == 1 else cv2.resize(gray, (gray.shape[1] // scale, gray.shape[0] // scale),
                                               interpolation=cv2.INTER_AREA)
    side = max(24, min(small.shape) // 5)  # a GRID face fills far more than a fifth of the frame
    boxes = det.detectMultiScale(small, scaleFactor=1.1, minNeighbors=5, minSize=(side, side))
    if len(boxes) == 0:
        return np.zeros((0, 4), dtype=np.float64)
    boxes = np.asarray(boxes, dtype=np.float64) * scale
    return boxes[np.argsort(-boxes[:, 2] * boxes[:, 3])]


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    if width <= 1 or len(x) < 2:
        return x
    pad = width // 2
    xp = np.pad(x, (pad, width - 1 - pad), mode="edge")
    return np.convolve(xp, np.ones(width) / width, mode="valid")


def crop_lips(
    frames: np.ndarray,
    *,
    size: tuple[int, int] = LIP_SHAPE,
    detect_every: int = 5,
    smooth_frames: int = 5,
    detector: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Crop the mouth region of grayscale frames and resize it to ``size`` (H, W).

    Method: run ``detector`` (default :func:`detect_faces`) on every ``detect_every``-th
    frame and keep the largest face per frame; drop detections whose centre lies more than
    a quarter of the median face width from the median centre (a stray box on the
    collar or background); take the median face width; place the mouth by
    :data:`MOUTH_BOX` in each detected face; interpolate the mouth centre linearly over
    the frames between detections and smooth it with a ``smooth_frames`` moving average,
    so the crop follows slow head motion without jitter.  The crop keeps the output's
    aspect ratio; parts outside the frame repeat the edge pixels.

    If no face is found in any sampled frame (or OpenCV lacks its cascade file, which is
    warned about once), the fixed :data:`FALLBACK_MOUTH` crop is used.

    Returns:
        uint8 frames (T, H, W) and a dict with ``lip_crop`` ("haar" or "fallback"),
        ``face_box`` (median x, y, w, h, or None), ``mouth_box`` (median x, y, w, h of the crop)
        and ``face_detections`` (frames with a face / frames searched).
    """

    frames = np.asarray(frames)
    if frames.ndim != 3 or len(frames) == 0:
        raise ValueError(f"expected grayscale frames (T, H, W), got shape {frames.shape}")
    out_h, out_w = int(size[0]), int(size[1])
    if out_h <= 0 or out_w <= 0:
        raise ValueError(f"size must be positive (H, W), got {size}")
    T, H, W = frames.shape
    detect = detector or detect_faces
    idx = list(range(0, T, max(1, detect_every)))
    if idx[-1] != T - 1:
        idx.append(T - 1)  # pin the trajectory's end instead of extrapolating
    hits: list[tuple[int, np.ndarray]] = []
    for i in idx:
        boxes = np.asarray(detect(frames[i]), dtype=np.float64).reshape(-1, 4)
        if len(boxes):
            hits.append((i, boxes[0]))

    meta: dict[str, Any] = {"face_detections": f"{len(hits)}/{len(idx)}"}
    if hits:
        boxes = np.stack([b for _, b in hits])
        centres = boxes[:, :2] + boxes[:, 2:] / 2
        med_c, med_w = np.median(centres, axis=0), float(np.median(boxes[:, 2]))
        keep = np.linalg.norm(centres - med_c, axis=1) <= 0.25 * med_w
        boxes, times = boxes[keep], np.asarray([i for i, _ in hits])[keep]
        face = np.median(boxes, axis=0)
        mx = boxes[:, 0] + MOUTH_BOX["cx"] * boxes[:, 2]
        my = boxes[:, 1] + MOUTH_BOX["cy"] * boxes[:, 3]
        t = np.arange(T)
        cx = _smooth(np.interp(t, times, mx), smooth_frames)
        cy = _smooth(np.interp(t, times, my), smooth_frames)
        crop_w = MOUTH_BOX["width"] * float(face[2])
        meta.update(lip_crop="haar", face_box=[round(float(v), 1) for v in face])
    else:
        cx = np.full(T, FALLBACK_MOUTH["cx"] * W)
        cy = np.full(T, FALLBACK_MOUTH["cy"] * H)
        crop_w = FALLBACK_MOUTH["width"] * W
        meta.update(lip_crop="fallback", face_box=None)
    crop_w = max(2.0, crop_w)
    crop_h = crop_w * out_h / out_w
    meta["mouth_box"] = [
        round(float(np.median(cx) - crop_w / 2), 1),
        round(float(np.median(cy) - crop_h / 2), 1),
        round(crop_w, 1),
        round(crop_h, 1),
    ]

    out = np.empty((T, out_h, out_w), dtype=np.uint8)
    # Whole-pixel crops of one fixed size: every frame is scaled identically.
    w_px, h_px = max(2, int(round(crop_w))), max(1, int(round(crop_h)))
    for i in range(T):
        x0, y0 = int(round(cx[i] - w_px / 2)), int(round(cy[i] - h_px / 2))
        out[i] = crop_resize(frames[i], x0, y0, w_px, h_px, out_w, out_h)
    return out, meta


def crop_resize(frame: np.ndarray, x0: int, y0: int, w: int, h: int, out_w: int, out_h: int) -> np.ndarray:
    """The ``w`` x ``h`` patch of a grayscale ``frame`` whose top-left corner is ``(x0, y0)``, resized to
    ``out_w`` x ``out_h`` (uint8).

    The patch may reach outside the frame: those pixels repeat the frame's edge. Area averaging when
    shrinking avoids aliasing.
    """
    import cv2

    H, W = frame.shape
    pad = max(0, -x0, -y0, x0 + w - W, y0 + h - H)
    f = np.pad(frame, pad, mode="edge") if pad else frame
    patch = np.ascontiguousarray(f[y0 + pad : y0 + pad + h, x0 + pad : x0 + pad + w])
    interp = cv2.INTER_AREA if w > out_w else cv2.INTER_LINEAR
    return cv2.resize(patch, (out_w, out_h), interpolation=interp)
