"""Speech synthesis for NAVIR: espeak-ng audio with engine timings, speakers, lip frames, clips.

``speak(sentence, speaker)`` is the one-call entry point; the parts are
:mod:`.tts` (espeak-ng), :mod:`.speakers` (voices and faces), :mod:`.visemes`
(phonemes -> articulator trajectories), :mod:`.lips` (the renderer) and
:mod:`.clip` (the Clip type and its files).
"""

from navir_avsr.media.clip import Clip, WordSpan
from .lips import render_lips
from .speakers import ACCENTS, MAX_CLIP_SECONDS, SPLITS, Face, Speaker, speaker_pool
from .synth import NOISE_FLOOR_DB, speak, speak_with_timeline
from .tts import EspeakError, Phoneme, Utterance, speakable, synthesize
from .visemes import mouth_opening

__all__ = [
    "Clip",
    "WordSpan",
    "EspeakError",
    "Phoneme",
    "Utterance",
    "synthesize",
    "speakable",
    "Face",
    "Speaker",
    "ACCENTS",
    "SPLITS",
    "MAX_CLIP_SECONDS",
    "speaker_pool",
    "render_lips",
    "mouth_opening",
    "speak",
    "speak_with_timeline",
    "NOISE_FLOOR_DB",
]
