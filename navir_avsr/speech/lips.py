"""The lip-region renderer: articulator trajectories -> grayscale 25 fps lip frames.

Each frame is drawn with OpenCV at twice the output size (antialiased
fixed-point polygons) and area-downscaled: skin with a lighting gradient, a
static texture and shading (nose base, nasolabial folds, chin crease), the dark
mouth interior with upper teeth and tongue when visible, the upper lip with its
cupid's bow, the fuller lower lip with a highlight.  The shapes follow the
trajectories of :mod:`.visemes`; the head sways a little, and the camera adds
blur, gain flicker and noise.  The skin is drawn once per face and size and
cached, so a frame costs a handful of polygon fills.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import cv2
import numpy as np

from navir_avsr.media.spec import FPS, LIP_SHAPE

from .speakers import Face
from .tts import Phoneme
from .visemes import OPEN, ROUND, SPREAD, TEETH, TONGUE, TUCK, frame_times, trajectory

__all__ = ["render_lips", "SUPERSAMPLE", "luma"]

#: Drawing resolution relative to the output (antialiasing does the rest).
SUPERSAMPLE = 2
_N = 17  # contour points per lip edge
_SHIFT = 4  # cv2 fixed-point fraction bits: sub-pixel contours
_X = np.linspace(-1.0, 1.0, _N)
_MID8 = np.abs(_X) <= 0.8  # teeth and tongue span the middle of the opening
_MID5 = np.abs(_X) <= 0.55  # lip highlight and chin crease


def luma(rgb: Sequence[int]) -> float:
    """ITU-R BT.601 luminance of an RGB colour."""
    r, g, b = rgb
    return 0.299 * r + 0.587 * g + 0.114 * b


def _margin(hs: int) -> int:
    return int(np.ceil(0.12 * hs)) + 2


@lru_cache(maxsize=64)
def _skin(face: Face, hs: int, ws: int) -> np.ndarray:
    """The static skin around the mouth at drawing size plus a margin for head motion (uint8)."""
    m = _margin(hs)
    H, W = hs + 2 * m, ws + 2 * m
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    xn, yn = (x - W / 2) / (W / 2), (y - H / 2) / (H / 2)
    base = luma(face.skin_rgb) * face.ambient
    light = 1.0 + face.light_strength * (np.cos(face.light_angle) * -xn + np.sin(face.light_angle) * -yn) / 1.4
    img = base * light
    cx = W / 2 + face.offset[0] * ws
    cy = m + (face.mouth_y + face.offset[1]) * hs
    # Nose base above the lip: a soft shadow, darker in its middle.
    nose = np.exp(-(((x - cx) / (0.20 * ws)) ** 2 + ((y - (cy - 0.62 * hs)) / (0.16 * hs)) ** 2))
    img *= 1.0 - 0.28 * nose
    # Philtrum groove and nasolabial folds: faint darker curves.
    phil = np.exp(-(((x - cx) / (0.035 * ws)) ** 2)) * np.clip((cy - y) / (0.45 * hs), 0, 1) * (y < cy)
    img *= 1.0 - 0.06 * phil
    half = 0.5 * face.mouth_width * ws * face.scale
    for side in (-1, 1):
        fx = cx + side * (half + 0.06 * ws + 0.05 * ws * (cy - y) / hs)  # slanting out towards the nose
        fold = np.exp(-(((x - fx) / (0.018 * ws)) ** 2)) * np.exp(-(((y - cy + 0.1 * hs) / (0.35 * hs)) ** 2))
        img *= 1.0 - 0.10 * fold
    # Jaw shading towards the bottom corners.
    img *= 1.0 - 0.10 * np.clip(yn, 0, None) ** 2 * np.abs(xn)
    tex = np.random.default_rng(face.texture_seed).normal(0.0, 1.0, (H, W)).astype(np.float32)
    tex = cv2.GaussianBlur(tex, (0, 0), 0.8 * SUPERSAMPLE)
    img += face.texture * tex / max(float(tex.std()), 1e-6)
    return np.clip(img, 0, 255).astype(np.uint8)


def _head_motion(n: int, fps: float, face: Face, rng: np.random.Generator, hs: int) -> np.ndarray:
    """Per-frame (dx, dy, droll) of a slow sway: two sinusoids per axis plus a little jitter."""
    t = np.arange(n) / fps
    out = np.zeros((n, 3))
    amp = (face.head_motion * hs, face.head_motion * hs * 0.7, face.head_motion * 1.5)
    for k in range(3):
        for _ in range(2):
            f, ph = rng.uniform(0.2, 1.3), rng.uniform(0, 2 * np.pi)
            out[:, k] += amp[k] * rng.uniform(0.3, 0.7) * np.sin(2 * np.pi * f * t + ph)
        out[:, k] += amp[k] * 0.08 * rng.normal(size=n)
    return out


def _contours(p: np.ndarray, face: Face, hs: int, ws: int) -> dict[str, np.ndarray]:
    """Lip contours for all frames at once: name -> (T, K, 2) points relative to the mouth centre."""
    o, ro, sp, tu, te = (p[:, i:i + 1] for i in (OPEN, ROUND, SPREAD, TUCK, TEETH))
    x = _X[None, :]
    s = face.scale
    hw = 0.5 * ws * face.mouth_width * s * (1.0 + 0.14 * sp - 0.26 * ro)
    gap = o * 0.52 * hs * s
    # The jaw carries the lower lip: it moves more than the upper one.
    up, down = 0.32 * gap + tu * 0.05 * hs, 0.68 * gap - tu * 0.015 * hs
    e = 0.55 + 0.25 * ro - 0.25 * sp  # rounder opening when rounded, flatter when spread
    prof = (1.0 - x * x) ** e
    ki = 0.88 - 0.22 * ro * np.minimum(o * 3, 1)  # the opening narrows with rounding
    corner_y = -(face.corner_lift + 0.015 * sp[:, 0]) * hs
    iu_y = -up * prof + corner_y[:, None] * (1 - prof)
    il_y = down * prof + corner_y[:, None] * (1 - prof)
    bow = face.cupid_bow
    ushape = (1 - x * x) ** 0.7 * (1 + 0.35 * bow * np.exp(-(((np.abs(x) - 0.3) / 0.16) ** 2))
                                   - 0.45 * bow * np.exp(-((x / 0.13) ** 2)))
    tu_px = face.upper_lip * hs * s * (1 + 0.35 * ro) * (1 - 0.3 * face.pitch)
    tl_px = face.lower_lip * hs * s * (1 + 0.30 * ro) * (1 - 0.45 * tu) * (1 + 0.3 * face.pitch)
    ou_y = iu_y - tu_px * ushape
    ol_y = il_y + tl_px * (1 - x * x) ** 0.55
    xo, xi = x * hw, x * hw * ki
    # Teeth hang from the upper gum; the tongue rests on the floor of the mouth.
    teeth_h = np.minimum(0.10 * hs * s * (0.4 + te), np.maximum(il_y - iu_y, 0))
    # the dental arch: the lower edge of the teeth curves up towards the corners
    tt_y = np.minimum(iu_y + teeth_h * np.clip(1 - (x / 0.8) ** 2, 0, 1) ** 0.5, il_y)
    tongue_y = np.maximum(il_y - (0.05 + 0.10 * p[:, TONGUE:TONGUE + 1]) * hs * s * (1 - (x / 0.85) ** 2).clip(0), iu_y)

    def pts(xx, yy):
        return np.stack(np.broadcast_arrays(xx, yy), axis=-1)

    corners_x = np.concatenate([-hw, hw], axis=1)  # (T, 2)
    left = np.stack([corners_x[:, :1], corner_y[:, None]], axis=-1)
    right = np.stack([corners_x[:, 1:], corner_y[:, None]], axis=-1)
    inner_u, inner_l = pts(xi, iu_y), pts(xi, il_y)
    return {
        "interior": np.concatenate([left, inner_u, right, inner_l[:, ::-1]], axis=1),
        "teeth": np.concatenate([pts(xi, iu_y)[:, _MID8], pts(xi, tt_y)[:, _MID8][:, ::-1]], axis=1),
        "tongue": np.concatenate([pts(xi, tongue_y)[:, _MID8], pts(xi, il_y)[:, _MID8][:, ::-1]], axis=1),
        "upper": np.concatenate([left, pts(xo, ou_y), right, inner_u[:, ::-1]], axis=1),
        "lower": np.concatenate([left, inner_l, right, pts(xo, ol_y)[:, ::-1]], axis=1),
        "highlight": pts(xo, il_y + 0.45 * tl_px * (1 - x * x) ** 0.55)[:, _MID5],
        "junction": np.concatenate([left, inner_u, right], axis=1),
        "crease": pts(xo, ol_y + 0.07 * hs * s * (1 - x * x))[:, _MID5],
    }


def _place(c: np.ndarray, cx: np.ndarray, cy: np.ndarray, roll: np.ndarray, yaw: float, hw: float) -> np.ndarray:
    """Apply yaw squeeze, roll and translation; to cv2 fixed-point int32."""
    x, y = c[..., 0], c[..., 1]
    x = x * (1.0 - 0.3 * yaw * x / hw)
    cr, sr = np.cos(roll)[:, None], np.sin(roll)[:, None]
    xr, yr = x * cr - y * sr + cx[:, None], x * sr + y * cr + cy[:, None]
    return np.ascontiguousarray(np.round(np.stack([xr, yr], axis=-1) * (1 << _SHIFT)), dtype=np.int32)


def render_lips(
    phonemes: Sequence[Phoneme],
    n_frames: int,
    face: Face,
    rng: np.random.Generator,
    *,
    fps: float = FPS,
    size: tuple[int, int] = LIP_SHAPE,
) -> np.ndarray:
    """Grayscale lip-region frames for a phoneme timeline.

    Args:
        phonemes: the timeline (seconds, clip time).
        n_frames: number of frames; frame i shows time (i + 0.5) / fps.
        face: the speaker's face.
        rng: drives head motion and camera noise (seed it for determinism).
        fps: frame rate.
        size: (height, width) of the output.

    Returns:
        uint8 array (n_frames, height, width).
    """
    H, W = int(size[0]), int(size[1])
    if n_frames <= 0:
        return np.zeros((0, H, W), np.uint8)
    hs, ws = H * SUPERSAMPLE, W * SUPERSAMPLE
    skin = _skin(face, hs, ws)
    m = _margin(hs)
    p = trajectory(phonemes, frame_times(n_frames, fps), face)
    motion = _head_motion(n_frames, fps, face, rng, hs)
    shift = np.clip(np.round(motion[:, :2]), -m + 1, m - 1).astype(int)
    # The skin moves by whole drawing pixels, the lips by the exact sway.
    cx = ws / 2 + face.offset[0] * ws + motion[:, 0]
    cy = (face.mouth_y + face.offset[1]) * hs + motion[:, 1]
    roll = face.roll + motion[:, 2]
    hw_rest = 0.5 * ws * face.mouth_width * face.scale
    shapes = {k: _place(v, cx, cy, roll, face.yaw, hw_rest) for k, v in _contours(p, face, hs, ws).items()}

    lip = luma(face.lip_rgb) * face.ambient
    skin_g = luma(face.skin_rgb) * face.ambient
    col = {
        "interior": float(face.mouth_dark),
        "teeth": float(face.teeth_grey) * face.ambient * 0.72,  # in the mouth's shadow
        "tongue": lip * 0.7,
        "upper": lip * 0.86,
        "lower": lip * 1.0,
        "highlight": min(255.0, lip + 0.14 * (255.0 - lip)),
        "junction": min(lip * 0.55, face.mouth_dark + 25.0),
        "crease": skin_g * 0.86,
    }
    lw = max(1, SUPERSAMPLE)
    out = np.empty((n_frames, H, W), np.float32)
    aa = cv2.LINE_AA
    for i in range(n_frames):
        dx, dy = shift[i]
        canvas = skin[m - dy:m - dy + hs, m - dx:m - dx + ws].copy()
        cv2.polylines(canvas, [shapes["crease"][i]], False, col["crease"], 2 * lw, aa, _SHIFT)
        cv2.fillPoly(canvas, [shapes["interior"][i]], col["interior"], aa, _SHIFT)
        if p[i, OPEN] > 0.04:
            cv2.fillPoly(canvas, [shapes["tongue"][i]], col["tongue"], aa, _SHIFT)
            cv2.fillPoly(canvas, [shapes["teeth"][i]], col["teeth"], aa, _SHIFT)
        cv2.fillPoly(canvas, [shapes["upper"][i]], col["upper"], aa, _SHIFT)
        cv2.fillPoly(canvas, [shapes["lower"][i]], col["lower"], aa, _SHIFT)
        cv2.polylines(canvas, [shapes["highlight"][i]], False, col["highlight"], lw, aa, _SHIFT)
        cv2.polylines(canvas, [shapes["junction"][i]], False, col["junction"], lw, aa, _SHIFT)
        out[i] = cv2.resize(canvas, (W, H), interpolation=cv2.INTER_AREA)

    if face.blur > 0:
        for i in range(n_frames):
            out[i] = cv2.GaussianBlur(out[i], (0, 0), face.blur)
    # Camera: a per-clip gain, per-frame flicker, sensor noise.
    gain = 1.0 + rng.normal(0.0, 0.03) + rng.normal(0.0, 0.006, (n_frames, 1, 1))
    out = out * gain + rng.normal(0.0, face.noise, out.shape)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)
