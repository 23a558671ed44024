"""What a real camera does to lip video: blur, occlusion, dropped frames, a turned face.

Each degradation acts on the (T, H, W) uint8 lip frames of a clip and keeps
their number and size, so audio and video stay aligned:

``blur``       out of focus: a Gaussian blur of sigma 2.5 px (of a 44x88 crop).
``occlusion``  a hand or a microphone in front of the mouth: a grey block over
               40 % of the crop's area, at a random place, the same in every frame.
``drop``       a stalling stream: 40 % of the frames replaced by the last frame
               that got through (runs of 1-5 frames).
``turn``       the face turned 30 degrees from the camera: the crop squeezed to
               cos(30 deg) of its width towards one side and darkened on the far side.
``frozen``     a stream stalled for the whole command: every frame is the one at a
               random instant of the clip.
``lost``       the camera gives nothing: a flat grey picture (a random level 90-170)
               with the sensor's noise (2 grey levels), the same in every frame.

:data:`DEGRADATIONS` lists them; :func:`degrade` applies one, seeded, to frames and
:func:`degrade_clip` to a :class:`~navir_avsr.media.clip.Clip`. ``frozen`` and ``lost`` leave
nothing of the lips to read: they test that an audio-visual model then hears as well as an
audio-only one. ``strength`` does not scale them.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from navir_avsr.media.clip import Clip

__all__ = ["DEGRADATIONS", "degrade", "check_degradation", "degrade_clip", "DEGRADE_META"]

DEGRADATIONS: tuple[str, ...] = ("blur", "occlusion", "drop", "turn", "frozen", "lost")
#: Key of :attr:`Clip.meta <navir_avsr.media.clip.Clip.meta>` under which :func:`degrade_clip` notes the fault.
DEGRADE_META = "video_degrade"


def check_degradation(kind: str) -> str:
    """``kind`` if it names a degradation, else ``ValueError`` listing them."""
    if kind not in DEGRADATIONS:
        raise ValueError(f"unknown video degradation {kind!r}; expected one of {', '.join(DEGRADATIONS)}")
    return kind


def degrade(frames: np.ndarray, kind: str, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """``frames`` as the camera fault ``kind`` leaves them (uint8, same shape).

    ``strength`` scales the fault (1.0 = the levels in the module docstring;
    training draws weaker and stronger ones).
    """
    import cv2

    check_degradation(kind)
    f = np.ascontiguousarray(np.asarray(frames, dtype=np.uint8))
    if f.ndim != 3 or f.shape[0] == 0:
        raise ValueError(f"lip frames must be (T, H, W) with T > 0, got shape {f.shape}")
    T, H, W = f.shape
    s = max(0.0, float(strength))
    if kind == "blur":
        sigma = 2.5 * s * H / 44.0
        if sigma <= 0:
            return f.copy()
        return np.stack([cv2.GaussianBlur(x, (0, 0), sigmaX=sigma) for x in f])
    if kind == "occlusion":
        area = min(0.9, 0.4 * s)
        h = int(round(H * math.sqrt(area * rng.uniform(0.6, 1.6))))
        w = int(round(area * H * W / max(h, 1)))
        h, w = min(h, H), min(w, W)
        y, x = int(rng.integers(0, H - h + 1)), int(rng.integers(0, W - w + 1))
        out = f.copy()
        out[:, y:y + h, x:x + w] = int(rng.integers(60, 200))
        return out
    if kind == "drop":
        share = min(0.9, 0.4 * s)
        keep = np.ones(T, bool)
        t = 1
        while t < T:
            if rng.random() < share / 3:
                run = int(rng.integers(1, 6))
                keep[t:t + run] = False
                t += run
            t += 1
        idx = np.maximum.accumulate(np.where(keep, np.arange(T), 0))
        return f[idx]
    if kind == "frozen":
        return np.repeat(f[int(rng.integers(T))][None], T, axis=0)
    if kind == "lost":
        grey = np.clip(rng.normal(rng.uniform(90, 170), 2.0, (H, W)), 0, 255).astype(np.uint8)
        return np.repeat(grey[None], T, axis=0)
    # turn
    angle = math.radians(30.0 * s)
    new_w = max(2, int(round(W * math.cos(angle))))
    side = int(rng.integers(2))
    squeezed = cv2.resize(f.reshape(T * H, W), (new_w, T * H), interpolation=cv2.INTER_AREA).reshape(T, H, new_w)
    out = np.empty_like(f)
    pad = W - new_w
    edge = squeezed[:, :, :1] if side == 0 else squeezed[:, :, -1:]
    fill = np.repeat(edge, pad, axis=2) if pad else np.zeros((T, H, 0), np.uint8)
    out[:] = np.concatenate([fill, squeezed] if side == 0 else [squeezed, fill], axis=2)
    shade = np.linspace(1.0 - 0.5 * math.sin(angle), 1.0, W)
    shade = shade if side == 0 else shade[::-1]
    return np.clip(out * shade[None, None, :], 0, 255).astype(np.uint8)


def degrade_clip(clip: Clip, kind: str | None, rng: np.random.Generator, strength: float = 1.0) -> Clip:
    """``clip`` with its lip frames as the camera fault ``kind`` leaves them (:func:`degrade`).

    The one way a clip gets a camera fault: audio, words and the frame count are
    unchanged, the fault is drawn from ``rng`` (same state, same frames) and its
    name noted in ``meta[DEGRADE_META]`` (and so in :meth:`Clip.record`).
    ``kind=None`` returns ``clip`` itself without touching ``rng``.

    Raises:
        ValueError: an unknown ``kind`` (:func:`check_degradation`).
    """
    if kind is None:
        return clip
    check_degradation(kind)
    return replace(clip, frames=degrade(clip.frames, kind, rng, strength), meta={**clip.meta, DEGRADE_META: kind})
