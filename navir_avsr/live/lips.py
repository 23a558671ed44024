"""The lip crop of a live stream, one frame at a time, with the face detector the GRID reader uses.

:func:`navir_avsr.data.lipcrop.crop_lips` crops a whole clip at once (median face, interpolated
and smoothed mouth track). A live stream cannot wait for the clip's end, so :class:`LipCropper`
keeps the same geometry (OpenCV's Haar face cascade, :func:`~navir_avsr.data.lipcrop.detect_faces`;
the mouth placed in the face box by :data:`~navir_avsr.data.lipcrop.MOUTH_BOX`) and tracks it
causally: the detector runs on every ``detect_every``-th frame, a box whose centre jumps by more
than a quarter of the face width from the track is taken as a stray (as ``crop_lips`` does) unless
the track is stale, and the mouth centre and size follow the detections with an exponential
moving average, so the crop moves with the head without jitter.

Why Haar and not MediaPipe's face landmarks (what the NAVIR paper used): the ``mediapipe`` 1.2.2
wheel ships no face model (the Tasks API loads a ``face_landmarker.task`` file downloaded
separately, and the legacy ``solutions`` API with its bundled models is gone), and it requires
``opencv-contrib-python``, which installs a second ``cv2`` over ``opencv-python-headless``.

A face that leaves the picture: after ``lost_after`` frames without a detection the crops are
flagged as faceless (the crop stays where the mouth was last seen, or the fixed
:data:`~navir_avsr.data.lipcrop.FALLBACK_MOUTH` before any face), and the listening loop
reports it and does not let lips it never saw vouch for a command.

Video that already shows a lip crop (what ``navir corpus export`` writes) is only brought to
:data:`~navir_avsr.media.spec.LIP_SHAPE`: mode ``lips``, or ``auto`` for frames no larger than
twice the lip shape (the rule of ``navir corpus import --video auto``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from navir_avsr.data.lipcrop import FALLBACK_MOUTH, MOUTH_BOX, crop_resize, detect_faces, is_lip_crop
from navir_avsr.media.spec import LIP_SHAPE

__all__ = ["LipCropper", "CROP_MODES"]

#: How frames are read: ``auto`` (decided on the first frame by :func:`is_lip_crop`), ``face``
#: (find the face, crop the lips), ``lips`` (the frames are lip crops already).
CROP_MODES: tuple[str, ...] = ("auto", "face", "lips")


def _gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        import cv2

        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.shape[2] == 3 else img[..., 0]
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"expected a uint8 (H, W) or (H, W, 3) frame, got {img.dtype} {img.shape}")
    return img


class LipCropper:
    """Call with each frame (grey or BGR uint8) in capture order; returns ``(crop, face)``.

    ``crop`` is a (LIP_SHAPE) uint8 lip crop; ``face`` tells whether it follows a face seen within
    the last ``lost_after`` frames (always True in ``lips`` mode).

    Args:
        mode: one of :data:`CROP_MODES`.
        detect_every: run the detector on every n-th frame (also while no face is seen: the detector's
            cost, about 20 ms a frame on one core, stays bounded when the operator walks away).
        lost_after: frames without a detection after which the face counts as gone.
        smoothing: weight of the newest detection in the moving average of the mouth (0-1].
        detector: ``gray frame -> (n, 4) boxes (x, y, w, h), largest first`` (default
            :func:`~navir_avsr.data.lipcrop.detect_faces`).
    """

    def __init__(self, mode: str = "auto", *, detect_every: int = 5, lost_after: int = 15, smoothing: float = 0.5,
                 detector: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        if mode not in CROP_MODES:
            raise ValueError(f"mode must be one of {CROP_MODES}, got {mode!r}")
        if detect_every < 1 or lost_after < 1 or not 0 < smoothing <= 1:
            raise ValueError("detect_every and lost_after must be >= 1 and smoothing in (0, 1]")
        self.mode = mode
        self.detect_every, self.lost_after, self.smoothing = int(detect_every), int(lost_after), float(smoothing)
        self.detector = detector or detect_faces
        self._n = 0
        self._since_face: int | None = None  # frames since the last accepted detection (None: never)
        self._mouth: np.ndarray | None = None  # smoothed (cx, cy, width) of the crop, pixels

    @property
    def face_seen(self) -> bool:
        """Whether the face was detected within the last ``lost_after`` frames."""
        return self._since_face is not None and self._since_face < self.lost_after

    def __call__(self, image: np.ndarray) -> tuple[np.ndarray, bool]:
        gray = _gray(image)
        if self.mode == "auto":
            self.mode = "lips" if is_lip_crop(gray.shape) else "face"
        if self.mode == "lips":
            if gray.shape != LIP_SHAPE:
                import cv2

                gray = cv2.resize(gray, (LIP_SHAPE[1], LIP_SHAPE[0]), interpolation=cv2.INTER_AREA)
            return gray, True
        return self._track(gray)

    def _track(self, gray: np.ndarray) -> tuple[np.ndarray, bool]:
        H, W = gray.shape
        if self._since_face is not None:
            self._since_face += 1
        if self._n % self.detect_every == 0:
            boxes = np.asarray(self.detector(gray), dtype=np.float64).reshape(-1, 4)
            if len(boxes):
                self._accept(boxes[0])
        self._n += 1
        if self._mouth is None:
            cx, cy, cw = FALLBACK_MOUTH["cx"] * W, FALLBACK_MOUTH["cy"] * H, FALLBACK_MOUTH["width"] * W
        else:
            cx, cy, cw = self._mouth
        out_h, out_w = LIP_SHAPE
        w_px = max(2, int(round(cw)))
        h_px = max(1, int(round(cw * out_h / out_w)))
        crop = crop_resize(gray, int(round(cx - w_px / 2)), int(round(cy - h_px / 2)), w_px, h_px, out_w, out_h)
        return crop, self.face_seen

    def _accept(self, box: np.ndarray) -> None:
        x, y, w, h = box
        mouth = np.array([x + MOUTH_BOX["cx"] * w, y + MOUTH_BOX["cy"] * h, MOUTH_BOX["width"] * w])
        if self._mouth is not None and self.face_seen:
            face_w = self._mouth[2] / MOUTH_BOX["width"]
            if np.hypot(*(mouth[:2] - self._mouth[:2])) > 0.25 * face_w:
                return  # a stray box (collar, background) while the face is tracked
            mouth = self._mouth + self.smoothing * (mouth - self._mouth)
        self._mouth = mouth
        self._since_face = 0
