"""Which speech engine speaks for a speaker: espeak-ng, flite or Festival.

:data:`ENGINES` lists them; :data:`TRAINING_ENGINES` are the ones speaker
pools draw training voices from.  Festival is never among them: it is the
held-out engine of the unseen-synthesizer check (:mod:`.festival`).
"""

from __future__ import annotations

from .tts import Utterance

__all__ = ["ENGINES", "TRAINING_ENGINES", "HELDOUT_ENGINES", "synthesize_speaker"]

ENGINES: tuple[str, ...] = ("espeak", "flite", "festival")
TRAINING_ENGINES: tuple[str, ...] = ("espeak", "flite")
HELDOUT_ENGINES: tuple[str, ...] = tuple(e for e in ENGINES if e not in TRAINING_ENGINES)


def synthesize_speaker(words: list[str], speaker) -> Utterance:
    """Speak grammar ``words`` in ``speaker``'s voice (a :class:`~.speakers.Speaker`) with its engine.

    Raises:
        SynthesisError: the engine is missing or failed (an :class:`EspeakError`,
            :class:`FliteError` or :class:`FestivalError`).
        ValueError: a speaker of an unknown engine.
    """
    if speaker.engine == "espeak":
        from .tts import speakable, synthesize

        return synthesize(speakable(" ".join(words)), speaker.voice, rate=speaker.rate, pitch=speaker.pitch,
                          pitch_range=speaker.pitch_range)
    if speaker.engine == "flite":
        from .flite import synthesize_flite

        return synthesize_flite(" ".join(words), speaker.variant, rate=speaker.rate, pitch=speaker.pitch,
                                pitch_range=speaker.pitch_range)
    if speaker.engine == "festival":
        from .festival import synthesize_festival

        return synthesize_festival(" ".join(words), speaker.variant, rate=speaker.rate)
    raise ValueError(f"unknown speech engine {speaker.engine!r}; expected one of {ENGINES}")
