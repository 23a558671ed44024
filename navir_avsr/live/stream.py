"""What a live source delivers: timestamped audio chunks, video frames, key presses and lost devices.

Two clocks, kept apart on purpose:

* the **audio clock** (``t``, seconds): the count of audio samples delivered so far divided by
  :data:`~navir_avsr.media.spec.SAMPLE_RATE`. It is the reference every stream is placed on: a
  video frame's ``t`` is the audio-clock instant it was captured at, a key press's ``t`` the
  instant it was pressed at (:class:`navir_avsr.live.align.ClockMap` does the mapping for devices);
* the **host clock** (``host``, seconds of :func:`time.monotonic`): when the item became
  available to the program. Latency is measured on it.

A source yields items in the order they became available; its audio chunks are contiguous
(each starts where the previous ended), so the audio clock has no gaps.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from navir_avsr.errors import NavirError

__all__ = ["LiveError", "AudioChunk", "VideoFrame", "KeyPress", "DeviceLost", "DeviceBack", "Item", "Source",
           "DEVICES"]

#: The devices a :class:`DeviceLost` names.
DEVICES: tuple[str, ...] = ("microphone", "camera")


class LiveError(NavirError, RuntimeError):
    """A live stream that cannot start or go on: a bad file, a model the source cannot feed."""


@dataclass(frozen=True, eq=False)
class AudioChunk:
    """``samples`` (float32 mono at SAMPLE_RATE) starting at audio-clock time ``t``, available at ``host``."""

    t: float
    samples: np.ndarray
    host: float

    @property
    def end(self) -> float:
        """Audio-clock time just after the last sample."""
        from navir_avsr.media.spec import SAMPLE_RATE

        return self.t + len(self.samples) / SAMPLE_RATE


@dataclass(frozen=True, eq=False)
class VideoFrame:
    """One camera or file frame captured at audio-clock time ``t``: (H, W) grey or (H, W, 3) BGR uint8."""

    t: float
    image: np.ndarray
    host: float


@dataclass(frozen=True)
class KeyPress:
    """The push-to-talk key, pressed at audio-clock time ``t`` (each press toggles: start, then end)."""

    t: float
    host: float


@dataclass(frozen=True)
class DeviceLost:
    """``device`` (one of :data:`DEVICES`) stopped delivering at audio-clock time ``t``; ``detail`` says how."""

    device: str
    t: float
    host: float
    detail: str = ""


@dataclass(frozen=True)
class DeviceBack:
    """``device`` delivers again from audio-clock time ``t`` (a camera plugged back in)."""

    device: str
    t: float
    host: float


Item = AudioChunk | VideoFrame | KeyPress | DeviceLost | DeviceBack


@runtime_checkable
class Source(Protocol):
    """A live stream: iterate it for :data:`Item` s; :meth:`close` releases its devices or files.

    Attributes:
        has_video: whether it delivers video frames at all.
        realtime: whether items arrive at the pace they were captured (devices, or a paced replay).
        name: what it plays, for messages.
    """

    has_video: bool
    realtime: bool
    name: str

    def __iter__(self) -> Iterator[Item]: ...

    def close(self) -> None: ...
