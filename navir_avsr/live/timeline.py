"""The recent past of each stream on the audio clock, kept once, cut out by time for each command.

Audio is kept as samples, lips as one :data:`~navir_avsr.media.spec.LIP_SHAPE` crop per 25 fps grid
instant (or None where the grid had no frame), each crop made once when its frame arrived. Both
keep at least ``horizon_s`` behind the newest data and forget what lies farther back (the audio
at most twice the horizon: it moves its samples down once per horizon), so a session of any
length holds a bounded amount.
"""

from __future__ import annotations

import math

import numpy as np

from navir_avsr.media.spec import FPS, SAMPLE_RATE

__all__ = ["AudioTimeline", "LipTimeline", "LipSlice"]


class AudioTimeline:
    """Contiguous float32 samples from audio time 0 on; at least the last ``horizon_s`` are kept."""

    def __init__(self, horizon_s: float = 30.0, sample_rate: int = SAMPLE_RATE) -> None:
        self.rate = int(sample_rate)
        self.horizon = int(horizon_s * self.rate)
        # Twice the horizon: the kept samples move down once per horizon, not on every append.
        self._buf = np.zeros(2 * max(self.horizon, self.rate), np.float32)
        self._start = 0  # sample index of _buf[0]
        self._len = 0

    @property
    def end(self) -> float:
        """Audio time just after the newest sample."""
        return (self._start + self._len) / self.rate

    @property
    def first(self) -> float:
        """Audio time of the oldest sample kept."""
        return self._start / self.rate

    def append(self, samples: np.ndarray) -> None:
        """Add the next samples (they continue the audio clock)."""
        x = np.asarray(samples, np.float32).reshape(-1)
        if self._len + x.size > self._buf.size:
            keep = min(self._len, self.horizon)
            drop = self._len - keep
            if keep + x.size > self._buf.size:
                self._buf = np.concatenate([self._buf[drop:self._len], np.zeros(x.size, np.float32)])
            else:
                self._buf[:keep] = self._buf[drop:self._len]
            self._start += drop
            self._len = keep
        self._buf[self._len:self._len + x.size] = x
        self._len += x.size

    def slice(self, t0: float, t1: float) -> np.ndarray:
        """A copy of the samples in ``[t0, t1)``, clipped to what is kept."""
        a = max(int(round(t0 * self.rate)) - self._start, 0)
        b = min(int(round(t1 * self.rate)) - self._start, self._len)
        return self._buf[a:b].copy() if b > a else np.zeros(0, np.float32)


class LipSlice:
    """Lip crops of one command: ``frames`` (T, H, W) uint8, and how much of it the camera really saw.

    Attributes:
        frames: the crops; missing instants repeat the nearest seen crop (None if none was seen).
        seen: share of the instants with a frame.
        face: share of the instants whose crop followed a detected face (1 for lip-crop video).
    """

    def __init__(self, frames: np.ndarray | None, seen: float, face: float) -> None:
        self.frames, self.seen, self.face = frames, seen, face


class LipTimeline:
    """One lip crop per grid instant ``k`` (time ``k / fps``) with a face flag, or None where missing."""

    def __init__(self, horizon_s: float = 30.0, fps: float = FPS) -> None:
        self.fps = float(fps)
        self.horizon = int(math.ceil(horizon_s * self.fps))
        self._crops: list[np.ndarray | None] = []
        self._face: list[bool] = []
        self._k0: int | None = None

    @property
    def end(self) -> float:
        """Audio time just after the newest instant (0 before any)."""
        return 0.0 if self._k0 is None else (self._k0 + len(self._crops)) / self.fps

    @property
    def last_seen(self) -> float | None:
        """Audio time of the newest instant that had a frame (None if none)."""
        for i in range(len(self._crops) - 1, -1, -1):
            if self._crops[i] is not None:
                return (self._k0 + i) / self.fps
        return None

    def put(self, k: int, crop: np.ndarray | None, face: bool) -> None:
        """Store instant ``k`` (instants arrive in order; a gap before ``k`` counts as missing)."""
        if self._k0 is None:
            self._k0 = k
        gap = k - (self._k0 + len(self._crops))
        if gap < 0:
            raise ValueError(f"grid instant {k} arrived after {self._k0 + len(self._crops) - 1}")
        self._crops.extend([None] * gap + [crop])
        self._face.extend([False] * gap + [bool(face and crop is not None)])
        extra = len(self._crops) - self.horizon
        if extra > 0:
            del self._crops[:extra], self._face[:extra]
            self._k0 += extra

    def slice(self, t0: float, t1: float) -> LipSlice:
        """The crops of the instants ``k`` with ``t0 <= k/fps < t1``, as many as the audio of that span has.

        Instants not yet stored (the camera lags the microphone) or missing count as unseen and
        repeat the nearest seen crop, so the clip keeps the audio's length.
        """
        n = max(int(round((t1 - t0) * self.fps)), 0)
        ka = math.ceil(t0 * self.fps - 1e-9)
        if n == 0 or self._k0 is None:
            return LipSlice(None, 0.0, 0.0)
        idx = np.arange(ka, ka + n) - self._k0
        have = np.array([0 <= i < len(self._crops) and self._crops[i] is not None for i in idx])
        if not have.any():
            return LipSlice(None, 0.0, 0.0)
        pos = np.flatnonzero(have)
        # The nearest seen instant for each: edges repeat, gaps take the closer side.
        nearest = pos[np.clip(np.searchsorted(pos, np.arange(n)), 0, len(pos) - 1)]
        before = pos[np.clip(np.searchsorted(pos, np.arange(n), side="right") - 1, 0, len(pos) - 1)]
        pick = np.where(np.abs(before - np.arange(n)) <= np.abs(nearest - np.arange(n)), before, nearest)
        frames = np.stack([self._crops[idx[j]] for j in pick])
        face = np.array([have[j] and self._face[idx[j]] for j in range(n)])
        return LipSlice(frames, float(have.mean()), float(face.mean()))
