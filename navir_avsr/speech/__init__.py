"""Speech synthesis for NAVIR: voices, engine timings, lip frames, and the noise, rooms and camera faults of the cell.

``speak(sentence, speaker)`` is the one-call entry point; the parts are
:mod:`.tts` (espeak-ng), :mod:`.speakers` (voices and faces), :mod:`.visemes`
(phonemes -> articulator trajectories), :mod:`.lips` (the renderer),
:mod:`.engines` (espeak-ng, flite, Festival) and :mod:`.noise`, :mod:`.room`,
:mod:`.camera` (what the cell does to a clip). Clips and their files are
:mod:`navir_avsr.media`.
"""

from .lips import render_lips
from .speakers import ACCENTS, SPLITS, Face, Speaker, speaker_pool
from .synth import NOISE_FLOOR_DB, speak, speak_with_timeline
from .tts import EspeakError, Phoneme, Utterance, speakable, synthesize
from .visemes import mouth_opening

__all__ = [
    "EspeakError",
    "Phoneme",
    "Utterance",
    "synthesize",
    "speakable",
    "Face",
    "Speaker",
    "ACCENTS",
    "SPLITS",
    "speaker_pool",
    "render_lips",
    "mouth_opening",
    "speak",
    "speak_with_timeline",
    "NOISE_FLOOR_DB",
]
