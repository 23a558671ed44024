"""Room reverberation: shoebox impulse responses from ``pyroomacoustics``, applied to clean speech.

Why pyroomacoustics: it is the maintained, widely used room simulator on
PyPI (image-source method in C++, Sabine inversion from a target RT60,
MIT licence), a plain wheel with no system libraries, and it gives a
physically grounded response for any room size and absorption instead of
the decaying-noise tails a hand-written version would make.

A room is drawn from a seeded generator: dimensions 3-10 m x 3-8 m x
2.5-4 m, the talker and the microphone at random places at least 0.5 m
from the walls and 0.7-3 m apart, wall absorption from Sabine's formula for
the target RT60.  Train and test rooms come from two salted seed families
(:func:`.noise.base.split_rng`), as noise does.  The response is scaled to
unit energy of its direct path, so reverberation keeps the speech level.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from navir_avsr.errors import NavirError
from navir_avsr.media.clip import Clip
from navir_avsr.media.spec import SAMPLE_RATE

__all__ = ["RoomError", "room_impulse_response", "reverberate", "check_rt60", "add_reverb", "RT60_RANGE", "REVERB_META"]

#: RT60 (seconds) accepted by :func:`room_impulse_response`; the training mix draws from 0.15-1.0 s.
RT60_RANGE: tuple[float, float] = (0.05, 2.0)
#: Key of :attr:`Clip.meta <navir_avsr.media.clip.Clip.meta>` under which :func:`add_reverb` notes the RT60 (s),
#: the same name as the ``reverb`` keyword and field of the env, the evaluations and the export.
REVERB_META = "reverb"
# Image-source order cap: enough for the tail down to -60 dB in the rooms drawn,
# without the cost of the full order for long RT60s (then the tail is shorter).
_MAX_ORDER = 40
# Shortest room side (m) when a room is shrunk to reach a short RT60.
_MIN_SIDE = 1.6


class RoomError(NavirError, ValueError):
    """A bad RT60, or pyroomacoustics is not installed."""


def check_rt60(rt60: float) -> float:
    """``rt60`` as a float if it lies in :data:`RT60_RANGE`, else :class:`RoomError`."""
    try:
        value = float(rt60)
    except (TypeError, ValueError):
        raise RoomError(f"reverb RT60 must be a number of seconds, got {rt60!r}") from None
    if not (RT60_RANGE[0] <= value <= RT60_RANGE[1]) or math.isnan(value):
        raise RoomError(f"reverb RT60 must lie in {RT60_RANGE[0]}..{RT60_RANGE[1]} s, got {rt60!r}")
    return value


def room_impulse_response(rt60: float, rng: np.random.Generator, sample_rate: int = SAMPLE_RATE,
                          split: str = "train") -> np.ndarray:
    """The impulse response (float32, 1-D) from a talker to a microphone in a random room of ``rt60``.

    Raises:
        RoomError: RT60 out of range, or pyroomacoustics missing.
    """
    from .noise.base import split_rng

    rt60 = check_rt60(rt60)
    try:
        import pyroomacoustics as pra
    except ImportError as exc:
        raise RoomError("room reverberation needs pyroomacoustics (pip install pyroomacoustics)") from exc
    r = split_rng(split, rng)
    dims = np.array([r.uniform(3, 10), r.uniform(3, 8), r.uniform(2.5, 4.0)])
    # Sabine's absorption grows with volume / surface: a room too large for a short RT60
    # would need absorption above 1 (inverse_sabine's ValueError), so shrink it until it fits,
    # no side below _MIN_SIDE (room for the talker and the microphone inside the margins).
    # A _MIN_SIDE cube reaches the shortest RT60 of RT60_RANGE, so the loop ends.
    while True:
        try:
            absorption, order = pra.inverse_sabine(rt60, dims)
            break
        except ValueError:
            dims = np.maximum(dims * 0.9, _MIN_SIDE)
    margin = 0.5
    for _ in range(100):
        src = np.array([r.uniform(margin, d - margin) for d in dims])
        mic = np.array([r.uniform(margin, d - margin) for d in dims])
        if 0.7 <= np.linalg.norm(src - mic) <= 3.0:
            break
    room = pra.ShoeBox(dims, fs=int(sample_rate), materials=pra.Material(float(absorption)),
                       max_order=int(min(order, _MAX_ORDER)))
    room.add_source(src)
    room.add_microphone(mic)
    room.compute_rir()
    rir = np.asarray(room.rir[0][0], dtype=np.float64)
    peak = int(np.argmax(np.abs(rir)))
    direct = rir[max(0, peak - 40):peak + 40]
    rir = rir[max(0, peak - 40):] / max(float(np.sqrt(np.sum(direct * direct))), 1e-12)
    return rir.astype(np.float32)


def reverberate(audio: np.ndarray, rir: np.ndarray) -> np.ndarray:
    """``audio`` convolved with ``rir``, cut to the input length (the response starts at its direct path)."""
    from scipy.signal import fftconvolve

    a = np.asarray(audio, dtype=np.float32)
    out = fftconvolve(a, np.asarray(rir, dtype=np.float32), mode="full")[: a.size]
    return out.astype(np.float32)


def add_reverb(clip: Clip, rt60: float | None, rng: np.random.Generator, split: str = "train") -> Clip:
    """``clip`` spoken in a random room of ``rt60`` seconds: the one way a clip gets reverberation.

    The room is drawn from ``rng`` (one draw, salted by ``split``: ``test`` for
    evaluation and unseen speakers, as noise), so the same generator state gives
    the same clip.  The audio keeps its length (:func:`reverberate`); a tail that
    would leave [-1, 1] is scaled down as a whole to :data:`.noise.mixing.PEAK`,
    as a noisy mix is.  Lip frames, words and timings are unchanged.  The RT60 is
    noted in ``meta[REVERB_META]`` (and so in :meth:`Clip.record`).

    ``rt60=None`` returns ``clip`` itself (dry) without touching ``rng``.

    Raises:
        RoomError: a bad RT60 (:func:`check_rt60`), or pyroomacoustics missing.
        ValueError: ``clip`` already holds noise (reverberation acts on clean speech,
            before noise is mixed) or was reverberated already.
    """
    from .noise.mixing import headroom

    if rt60 is None:
        return clip
    rt60 = check_rt60(rt60)
    if clip.noise is not None:
        raise ValueError(f"clip {clip.sentence!r} already holds {clip.noise} noise: reverberate the clean clip, "
                         f"then mix the noise")
    if REVERB_META in clip.meta:
        raise ValueError(f"clip {clip.sentence!r} is reverberated already (RT60 {clip.meta[REVERB_META]} s)")
    rir = room_impulse_response(rt60, rng, clip.sample_rate, split)
    audio = reverberate(clip.audio, rir)
    k = headroom(audio)
    if k != 1.0:
        audio = (audio * k).astype(np.float32)
    return replace(clip, audio=audio, meta={**clip.meta, REVERB_META: rt60})
