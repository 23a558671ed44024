"""Voice-activity cues that hear through the cell's noise: a learned detector, and the lips.

Both are called in stream order and say, for the instant they were given, whether the operator
is speaking. The listening loop (:mod:`.listen`) combines them with the segmenter
(:mod:`.segment`); docs/listen.md has the measurements each choice rests on.

:class:`SileroVad` runs Silero VAD (``silero-vad`` on PyPI, MIT licence), whose trained network
ships inside the wheel: nothing is downloaded. It is given 32 ms chunks (512 samples at 16 kHz,
the size the network was trained on) and answers per :data:`~.segment.FRAME_SAMPLES` frame with
the decision of the last whole chunk, with hysteresis (on at ``on``, off below ``off``). It tells
speech from machinery, hum and hiss at any level we tried; it cannot tell the operator from other
talkers (babble is speech).

:class:`LipActivity` watches the mouth in the lip crops: the share of dark pixels in the mouth
region (the open mouth is darker than lips and skin, whatever the lighting: the threshold is a
fraction of the crop's median), and its spread over the last :data:`LIP_WINDOW` frames. A mouth
that moves is speaking; a still one, or one swaying with the head, is not. How much a still mouth
seems to move depends on the face and the head's sway, so the spread must also clear
``floor_times`` the face's own floor: a low percentile of the spreads of the last
``floor_window_s`` (speech has closures and pauses, so the floor follows the still mouth), once
that much of the face has been seen. Acoustic noise does not
reach it, and the operator's lips are not the talkers' around them.
"""

from __future__ import annotations

import importlib.util
from collections import deque
from pathlib import Path

import numpy as np

from navir_avsr.media.spec import SAMPLE_RATE

from .stream import LiveError

__all__ = ["SileroVad", "LipActivity", "silero_available", "SILERO_CHUNK", "LIP_WINDOW", "MOUTH_DARK", "VAD_KINDS"]

#: Samples per Silero chunk at 16 kHz.
SILERO_CHUNK: int = 512
#: Lip frames the mouth's movement is measured over.
LIP_WINDOW: int = 5
#: A pixel of the mouth region is dark below this fraction of the crop's median.
MOUTH_DARK: float = 0.55
#: The acoustic detectors the loop offers (``ListenSettings.vad``).
VAD_KINDS: tuple[str, ...] = ("silero", "energy")


def _silero_file() -> Path | None:
    # Found without importing the package: its __init__ sets torch's thread count for the whole process.
    spec = importlib.util.find_spec("silero_vad")
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(next(iter(spec.submodule_search_locations))) / "data" / "silero_vad.jit"
    return path if path.is_file() else None


def silero_available() -> bool:
    """Whether the ``silero-vad`` package and its network are installed."""
    return _silero_file() is not None


class SileroVad:
    """Call with each :data:`~.segment.FRAME_SAMPLES`-sample frame in order; returns whether it is speech.

    Args:
        on: speech probability that starts speech.
        off: probability below which speech stops (hysteresis).

    Raises:
        LiveError: ``silero-vad`` is not installed.
    """

    def __init__(self, on: float = 0.5, off: float = 0.35) -> None:
        if not 0 < off <= on < 1:
            raise ValueError("need 0 < off <= on < 1")
        if SAMPLE_RATE != 16000:  # the network's rates are 8 and 16 kHz; navir's is 16 kHz
            raise LiveError(f"Silero VAD needs 16 kHz audio, navir's rate is {SAMPLE_RATE}")
        path = _silero_file()
        if path is None:
            raise LiveError("the silero voice-activity detector is not installed: pip install silero-vad "
                            "(or listen with the energy detector)")
        import warnings

        import torch

        self._torch = torch
        with warnings.catch_warnings():  # torch 2.13 deprecates TorchScript loading; the wheel ships a TorchScript file
            warnings.simplefilter("ignore", DeprecationWarning)
            self._model = torch.jit.load(str(path), map_location="cpu").eval()
        self._model.reset_states()
        self.on, self.off = float(on), float(off)
        self._buf = np.zeros(0, np.float32)
        self._speaking = False
        self.prob = 0.0

    def __call__(self, frame: np.ndarray) -> bool:
        self._buf = np.concatenate([self._buf, np.asarray(frame, np.float32)])
        while self._buf.size >= SILERO_CHUNK:
            chunk, self._buf = self._buf[:SILERO_CHUNK], self._buf[SILERO_CHUNK:]
            with self._torch.inference_mode():
                self.prob = float(self._model(self._torch.from_numpy(np.clip(chunk, -1.0, 1.0)), SAMPLE_RATE))
            self._speaking = self.prob >= (self.off if self._speaking else self.on)
        return self._speaking


class LipActivity:
    """Feed :meth:`put` each lip crop in order; :meth:`moving` says whether the mouth moved lately.

    Args:
        fps: the crops' frame rate.
        threshold: spread (standard deviation over :data:`LIP_WINDOW` frames) of the dark share
            of the mouth region above which the mouth is moving.
        hold_s: the mouth counts as moving this long after it last moved (it is still at the
            closures of stop consonants and between words).
        dark: a pixel of the mouth region is dark below this fraction of the crop's median
            (:data:`MOUTH_DARK`).
        floor_times, floor_window_s: the spread must also be this many times the face's floor
            (the 20th percentile of the spreads of the last ``floor_window_s``).
    """

    def __init__(self, fps: float, *, threshold: float = 0.006, hold_s: float = 0.3, dark: float = MOUTH_DARK,
                 floor_times: float = 3.0, floor_window_s: float = 6.0) -> None:
        if not threshold > 0 or not hold_s >= 0 or not 0 < dark < 1 or not floor_times >= 0 or not floor_window_s > 0:
            raise ValueError("need threshold > 0, hold_s >= 0, 0 < dark < 1, floor_times >= 0, floor_window_s > 0")
        self.fps, self.threshold, self.hold_s, self.dark = float(fps), float(threshold), float(hold_s), float(dark)
        self.floor_times = float(floor_times)
        self._open: deque[float] = deque(maxlen=LIP_WINDOW)
        self._spreads: deque[float] = deque(maxlen=max(LIP_WINDOW, int(round(floor_window_s * fps))))
        self._last_k: int | None = None
        self.last_moved: float | None = None  # the instant (seconds) of the last frame that moved

    @staticmethod
    def openness(crop: np.ndarray, dark: float = MOUTH_DARK) -> float:
        """The dark share of the mouth region of one grayscale crop (H, W)."""
        import cv2

        g = cv2.GaussianBlur(np.asarray(crop, np.float32), (0, 0), 1.0)  # the camera's grain is not the mouth
        h, w = g.shape[:2]
        region = g[h // 5: h - h // 8, w // 4: 3 * w // 4]
        return float(np.mean(region < dark * float(np.median(g))))

    def put(self, k: int, crop: np.ndarray | None) -> None:
        """Frame ``k`` of the grid (instant ``k / fps``), or None where the camera gave nothing."""
        if crop is None or (self._last_k is not None and k != self._last_k + 1):
            self._open.clear()  # a gap: the spread restarts
        self._last_k = k
        if crop is None:
            return
        self._open.append(self.openness(crop, self.dark))
        if len(self._open) < LIP_WINDOW:
            return
        spread = float(np.std(self._open))
        self._spreads.append(spread)
        # The face's floor counts once a whole window of it is known (the stream may start with speech).
        full = len(self._spreads) == self._spreads.maxlen
        floor = float(np.percentile(self._spreads, 20)) if full else 0.0
        if spread > max(self.threshold, self.floor_times * floor):
            self.last_moved = k / self.fps

    def moving(self, t: float) -> bool:
        """Whether the mouth moved within ``hold_s`` before audio time ``t``."""
        return self.last_moved is not None and t - self.last_moved <= self.hold_s
