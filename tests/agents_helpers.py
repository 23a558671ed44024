"""Fakes shared by the policy-training tests: a clip source without speech synthesis and a fixed recognizer."""

from __future__ import annotations

import numpy as np

from navir_avsr.lang.grammar import Command

#: One command of every verb, with a different object or target each (the experts' end-to-end tests).
ONE_PER_VERB = (
    Command("move", "green_cube", "bin"),
    Command("pick", "battery"),
    Command("place", "white_ball", "box"),
    Command("goto", location="up"),
    Command("rotate", "mouse"),
)

HEARD = "go home"  # what the fake recognizer always decodes


class SpyClips:
    """A clip source that records what was spoken and returns a tiny non-silent clip (no TTS)."""

    def __init__(self):
        self.spoken: list[str] = []

    def __call__(self, sentence, rng):
        self.spoken.append(sentence)
        return (0.01 * rng.standard_normal(1600)).astype(np.float32), np.zeros((10, 44, 88), np.uint8)


def always_go_home(audio, frames):
    """A recognizer that is handed the clip and always hears :data:`HEARD`."""
    assert audio.ndim == 1 and audio.size > 0 and frames.ndim == 3
    return HEARD
