"""The clip contract: the rates and sizes every stage of the flow agrees on.

Speech synthesis writes clips in this format, the environment carries them in
its observation, and the recognizer's features expect it. Other rates and
sizes are converted at the edges (readers resample audio and retime video; the
recognizer resamples and resizes what it is given).
"""

__all__ = ["SAMPLE_RATE", "FPS", "LIP_SHAPE", "MAX_CLIP_SECONDS"]

#: Audio samples per second (mono float32 in [-1, 1]).
SAMPLE_RATE: int = 16000

#: Lip video frames per second (GRID's and the paper's rate).
FPS: float = 25.0

#: (height, width) of a grayscale lip-region frame, uint8.
LIP_SHAPE: tuple[int, int] = (44, 88)

#: Longest command clip, in seconds; it sizes the environment's fixed-shape observation.
#: Every synthetic NAVIR clip fits: the slowest speaker of :mod:`navir_avsr.speech.speakers`
#: (lowest rate, slowest variant, any accent) on the longest sentence measures under 3.0 s of
#: speech (2.8 s with espeak-ng 1.52), plus at most 2 x 0.30 s of padding (tests/navir_avsr/test_speech_speakers.py).
MAX_CLIP_SECONDS: float = 4.0
