"""Putting the video on the audio clock: host time to audio time, and frames to the 25 fps grid.

A webcam and a microphone run on clocks of their own: the camera delivers "about 30 fps"
(often fewer, with stalls), the sound card samples at its crystal's idea of 16 kHz, and the two
drift apart by tens of milliseconds a minute. Counting frames would pair words with the wrong
lips after a while. So every stream is placed by **timestamps** on the audio clock
(:mod:`navir_avsr.live.stream`):

* :class:`ClockMap` maps host time (when a frame or key press arrived) to audio time. It is fed
  one pair per audio block (the host time the block arrived, the audio time of its end) and fits
  a straight line through the pairs of the last ``window_s`` seconds, so a rate difference
  (drift) is followed as well as the offset; the line averages out the jitter of callback times.
* :class:`FrameGrid` turns frames at irregular audio times into one frame per ``1/fps`` instant
  of the audio clock, the frame nearest that instant: a camera that runs fast has frames dropped,
  one that runs slow or stalls briefly has frames repeated, and an instant farther than
  ``max_hold_s`` from every frame is *missing* (a stall, an unplugged camera), never filled with
  a stale picture.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from navir_avsr.media.spec import FPS

__all__ = ["ClockMap", "FrameGrid"]


class ClockMap:
    """Host time -> audio time, a line fitted to recent ``(host, audio)`` pairs.

    Args:
        window_s: host seconds of pairs the line is fitted to (older pairs are dropped).
        min_pairs: with fewer pairs the rate is taken as 1 and only the offset is fitted (20 blocks
            of 10 ms: 0.2 s, over which a few milliseconds of callback jitter move the slope by 1-2 %).
    """

    def __init__(self, window_s: float = 10.0, min_pairs: int = 20) -> None:
        if window_s <= 0 or min_pairs < 2:
            raise ValueError("window_s must be positive and min_pairs at least 2")
        self.window_s, self.min_pairs = float(window_s), int(min_pairs)
        self._pairs: deque[tuple[float, float]] = deque()
        self._fit: tuple[float, float] | None = None  # (rate, offset) of the current pairs

    def add(self, host: float, audio_t: float) -> None:
        """One observation: audio time ``audio_t`` became available at host time ``host``."""
        self._pairs.append((float(host), float(audio_t)))
        while self._pairs[-1][0] - self._pairs[0][0] > self.window_s:
            self._pairs.popleft()
        self._fit = None

    @property
    def ready(self) -> bool:
        """Whether at least one pair has been seen."""
        return bool(self._pairs)

    @property
    def rate(self) -> float:
        """Audio seconds per host second (1 for clocks that agree); 1 before any pair."""
        return self._line()[0] if self._pairs else 1.0

    def to_audio(self, host: float) -> float:
        """The audio time at host time ``host``.

        Raises:
            ValueError: no pair has been added yet.
        """
        if not self._pairs:
            raise ValueError("the clock map has no observation yet")
        rate, offset = self._line()
        return rate * float(host) + offset

    def _line(self) -> tuple[float, float]:
        if self._fit is None:
            h = np.fromiter((p[0] for p in self._pairs), float, len(self._pairs))
            a = np.fromiter((p[1] for p in self._pairs), float, len(self._pairs))
            h0 = h[-1]  # fitted about the newest pair: large host times lose no precision
            if len(h) < self.min_pairs or h[-1] - h[0] <= 0:
                rate = 1.0
            else:
                dh = h - h0
                rate = float(np.dot(dh - dh.mean(), a - a.mean()) / np.dot(dh - dh.mean(), dh - dh.mean()))
            offset = float(np.mean(a - rate * (h - h0))) - rate * h0
            self._fit = (rate, offset)
        return self._fit


class FrameGrid:
    """Frames at audio times -> the frame nearest each ``k / fps`` instant (see the module docstring).

    :meth:`push` returns the grid instants it has decided, as ``(k, frame)`` pairs with ``frame`` None
    for a missing instant; every ``k`` from the first frame's instant on is returned exactly once,
    in order.

    Args:
        fps: the grid's rate (the recognizer's :data:`~navir_avsr.media.spec.FPS`).
        max_hold_s: an instant farther than this from both neighbouring frames is missing.
    """

    def __init__(self, fps: float = FPS, max_hold_s: float = 0.2) -> None:
        if fps <= 0 or max_hold_s <= 0:
            raise ValueError("fps and max_hold_s must be positive")
        self.fps, self.max_hold_s = float(fps), float(max_hold_s)
        self._prev: tuple[float, Any] | None = None
        self._next_k: int | None = None

    @property
    def next_index(self) -> int | None:
        """The first grid index not decided yet (None before the first frame)."""
        return self._next_k

    def push(self, t: float, frame: Any) -> list[tuple[int, Any]]:
        """Add the frame captured at audio time ``t``; returns the instants now decided."""
        t = float(t)
        if self._prev is None:
            self._prev = (t, frame)
            self._next_k = math.ceil(t * self.fps - 1e-9)
            return []
        pt, pframe = self._prev
        t = max(t, pt)  # a frame stamped before its predecessor (timestamp jitter) counts as simultaneous
        mid = 0.5 * (pt + t)
        out = []
        k = self._next_k
        while k / self.fps < mid:
            g = k / self.fps
            out.append((k, pframe if g - pt <= self.max_hold_s else None))
            k += 1
        # Up to the new frame's own time: no later frame can be nearer to those instants.
        while k / self.fps <= t + 1e-9:
            g = k / self.fps
            out.append((k, frame if t - g <= self.max_hold_s else None))
            k += 1
        self._next_k = k
        self._prev = (t, frame)
        return out
