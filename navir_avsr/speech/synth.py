"""One spoken sentence, audio and lips: grammar sentence + speaker -> :class:`Clip`."""

from __future__ import annotations

import math

import numpy as np

from navir_avsr.lang.grammar import NAVIR, Grammar
from navir_avsr.media.clip import Clip, WordSpan
from navir_avsr.media.io import resample
from navir_avsr.media.spec import FPS, LIP_SHAPE, SAMPLE_RATE

from .engines import synthesize_speaker
from .lips import render_lips
from .speakers import PAD_RANGE_S, Speaker
from .tts import Phoneme

__all__ = ["speak", "speak_with_timeline", "NOISE_FLOOR_DB"]

#: Level of the noise floor under every clip, relative to the speech power.
NOISE_FLOOR_DB = -40.0


def speak(
    sentence: str,
    speaker: Speaker,
    *,
    seed: int = 0,
    sample_rate: int = SAMPLE_RATE,
    fps: float = FPS,
    size: tuple[int, int] = LIP_SHAPE,
    grammar: Grammar = NAVIR,
) -> Clip:
    """Synthesise ``sentence`` as said by ``speaker``: waveform, lip frames, word timings.

    The speech gets seeded silence before and after (:data:`PAD_RANGE_S`) and a
    white noise floor :data:`NOISE_FLOOR_DB` below its power, because exact
    digital silence is a cue no real recording has.  The lips are rendered for
    ``ceil(duration * fps)`` frames.  Same arguments, same arrays.

    Raises:
        GrammarError: ``sentence`` is not in ``grammar`` (the word is named).
        SynthesisError: the speaker's engine is unavailable or failed.
    """
    return speak_with_timeline(sentence, speaker, seed=seed, sample_rate=sample_rate, fps=fps, size=size,
                               grammar=grammar)[0]


def speak_with_timeline(
    sentence: str,
    speaker: Speaker,
    *,
    seed: int = 0,
    sample_rate: int = SAMPLE_RATE,
    fps: float = FPS,
    size: tuple[int, int] = LIP_SHAPE,
    grammar: Grammar = NAVIR,
) -> tuple[Clip, tuple[Phoneme, ...]]:
    """:func:`speak`, also returning the phoneme timeline in clip time (seconds)."""
    words = grammar.validate(sentence)
    text = " ".join(words)
    utt = synthesize_speaker(list(words), speaker)
    audio = resample(utt.audio, utt.sample_rate, sample_rate)
    # One stream per purpose, so e.g. a change of frame size leaves the audio alone.
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, _stable_hash(speaker.id), _stable_hash(text)])
    pad_rng, noise_rng, lip_rng = (np.random.default_rng(s) for s in ss.spawn(3))
    lead_s, tail_s = pad_rng.uniform(*PAD_RANGE_S, size=2)
    lead, tail = int(round(lead_s * sample_rate)), int(round(tail_s * sample_rate))
    speech_power = float(np.mean(audio.astype(np.float64) ** 2)) if audio.size else 0.0
    audio = np.concatenate([np.zeros(lead, np.float32), audio, np.zeros(tail, np.float32)])
    floor = math.sqrt(max(speech_power, 1e-10) * 10 ** (NOISE_FLOOR_DB / 10))
    audio = (audio + noise_rng.normal(0.0, floor, audio.size)).astype(np.float32)
    np.clip(audio, -1.0, 1.0, out=audio)

    offset = lead / sample_rate
    phonemes = tuple(Phoneme(p.symbol, p.start + offset, p.end + offset) for p in utt.phonemes)
    # Word labels are the grammar's words (the spoken text may spell them differently).
    # Rounded to 10 us, the precision of the clip's JSON record, so a saved and
    # reloaded clip has exactly these spans.
    spans = tuple(WordSpan(w, round(s.start + offset, 5), round(s.end + offset, 5)) for w, s in zip(words, utt.words))
    duration = audio.size / sample_rate
    n_frames = int(math.ceil(duration * fps - 1e-9))
    frames = render_lips(phonemes, n_frames, speaker.face, lip_rng, fps=fps, size=size)
    clip = Clip(
        audio=audio,
        sample_rate=sample_rate,
        frames=frames,
        fps=float(fps),
        sentence=text,
        words=spans,
        speaker=speaker.id,
        noise=None,
        snr_db=None,
        meta={"voice": speaker.voice, "engine": speaker.engine, "rate": speaker.rate, "pitch": speaker.pitch,
              "seed": int(seed)},
    )
    return clip, phonemes



def _stable_hash(s: str) -> int:
    """A process-independent 32-bit hash (Python's hash() is salted per process)."""
    h = 2166136261
    for b in s.encode():
        h = ((h ^ b) * 16777619) & 0xFFFFFFFF
    return h
