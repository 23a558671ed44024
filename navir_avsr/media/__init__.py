"""The clip contract and its files: rates and sizes, the Clip type, WAV/MP4 I/O, atomic writes.

The bottom layer of the flow with :mod:`navir_avsr.lang`: every other stage
(speech synthesis, corpora, the recognizer, the environment, episode videos)
reads and writes clips through it.
"""

from navir_avsr.runtime.atomic import AtomicFile, atomic_write

from .clip import ALIGN_UNITS_PER_SECOND, Clip, WordSpan, read_align, write_align
from .io import (
    MediaError,
    read_any_audio,
    read_audio,
    read_video,
    resample,
    resample_frames,
    to_mono_float,
    write_video,
    write_wav,
)
from .mp4 import Mp4Writer
from .spec import FPS, LIP_SHAPE, MAX_CLIP_SECONDS, SAMPLE_RATE

__all__ = [
    "SAMPLE_RATE", "FPS", "LIP_SHAPE", "MAX_CLIP_SECONDS",
    "Clip", "WordSpan", "ALIGN_UNITS_PER_SECOND", "read_align", "write_align", "atomic_write", "AtomicFile",
    "MediaError", "read_audio", "read_any_audio", "write_wav", "read_video", "write_video", "to_mono_float",
    "resample", "resample_frames", "Mp4Writer",
]
