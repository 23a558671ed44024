"""flite (CMU Flite 2.2, Debian's ``flite`` package) as a second speech engine, with its own timings.

flite is a small unit-selection / statistical-parametric synthesizer: its
voices (``kal``, ``kal16`` diphone; ``awb``, ``rms``, ``slt`` clustergen,
built from recordings of real speakers) sound nothing like espeak's formant
synthesis, which is why training hears them.  The binary is run once per
utterance (20-50 ms); ``-psdur`` prints every segment with its end time, so
the lip renderer gets the engine's own timeline.  Pitch is set through the
voices' F0 target (``int_f0_target_mean``/``stddev``), tempo through
``duration_stretch``; flite is deterministic, so the same arguments give the
same samples.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import tempfile

import numpy as np

from .arpabet import phonemes_from_segments, words_from_counts
from .errors import SynthesisError
from .tts import Utterance

__all__ = ["FliteError", "FLITE_VOICES", "NATIVE_F0", "flite_binary", "synthesize_flite"]


class FliteError(SynthesisError):
    """flite is not installed, or it failed on a text."""


#: The general-purpose English voices of Debian's flite 2.2 (``flite -lv``;
#: ``awb_time`` only speaks clock times) and their measured median F0 in Hz.
#: ``rms`` takes its F0 from its own accent/phrase model (flite's SPAM F0), which
#: ignores the F0 target: ``pitch`` and ``pitch_range`` leave its F0 where it is.
NATIVE_F0: dict[str, float] = {"kal": 100.0, "kal16": 100.0, "awb": 131.0, "rms": 108.0, "slt": 182.0}
FLITE_VOICES: tuple[str, ...] = tuple(NATIVE_F0)
#: espeak's default tempo: ``rate`` below is words per minute on espeak's scale.
_NOMINAL_WPM = 175.0
_TIMEOUT_S = 30.0


def flite_binary() -> str:
    """Path of the ``flite`` program (``$NAVIR_FLITE`` or the PATH).

    Raises:
        FliteError: flite is not installed (``apt-get install flite``).
    """
    path = os.environ.get("NAVIR_FLITE") or shutil.which("flite")
    if not path:
        raise FliteError("flite is not installed: apt-get install flite (or set NAVIR_FLITE to the binary)")
    return path


def _run(args: list[str]) -> str:
    try:
        done = subprocess.run([flite_binary(), *args], capture_output=True, text=True, timeout=_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise FliteError(f"flite failed to run: {exc}") from exc
    if done.returncode != 0:
        raise FliteError(f"flite exited with {done.returncode}: {done.stderr.strip()[:300]}")
    return done.stdout


def _segments(stdout: str) -> list[tuple[str, float]]:
    segs = []
    for tok in stdout.split():
        name, sep, end = tok.rpartition(":")
        if sep and name:
            try:
                segs.append((name, float(end)))
            except ValueError:
                continue
    return segs


@functools.lru_cache(maxsize=4096)
def _phone_count(voice: str, word: str) -> int:
    """Speech phones of ``word`` said alone by ``voice`` (its lexicon's pronunciation)."""
    out = _run(["-voice", voice, "-ps", "-t", word, "-o", "none"])
    return sum(1 for p in out.split() if p not in ("pau", "h#"))


def synthesize_flite(text: str, voice: str, *, rate: int = 175, pitch: int = 50, pitch_range: int = 50) -> Utterance:
    """Speak ``text`` with a flite voice; audio and the engine's phone and word timeline.

    Args:
        text: words separated by spaces.
        voice: one of :data:`FLITE_VOICES`.
        rate: words per minute on espeak's scale (175 = ``duration_stretch`` 1: the voice's
            own tempo, except for ``kal`` and ``kal16``, whose own stretch is 1.1, rate 159).
        pitch: 0-99; 50 keeps the voice's F0, each 50 steps move it half an octave
            (no effect on ``rms``, see :data:`NATIVE_F0`).
        pitch_range: 0-99, the F0 spread (intonation) as a share of the mean (not ``rms`` either).

    Raises:
        FliteError: flite missing, an unknown voice, bad parameters or a failed synthesis.
    """
    if voice not in NATIVE_F0:
        raise FliteError(f"unknown flite voice {voice!r}; expected one of {FLITE_VOICES}")
    if not (40 <= rate <= 500 and 0 <= pitch <= 99 and 0 <= pitch_range <= 99):
        raise FliteError(f"flite parameters out of range: rate {rate}, pitch {pitch}, pitch_range {pitch_range}")
    words = text.split()
    if not words:
        raise FliteError("nothing to say: empty text")
    f0 = NATIVE_F0[voice] * 2.0 ** ((pitch - 50) / 100.0)
    spread = f0 * (0.04 + 0.16 * pitch_range / 99.0)
    stretch = _NOMINAL_WPM / float(rate)
    import soundfile as sf

    with tempfile.TemporaryDirectory(prefix="navir-flite-") as tmp:
        wav = os.path.join(tmp, "u.wav")
        out = _run(["-voice", voice, "--setf", f"int_f0_target_mean={f0:.2f}",
                    "--setf", f"int_f0_target_stddev={spread:.2f}", "--setf", f"duration_stretch={stretch:.4f}",
                    "-psdur", "-t", " ".join(words), "-o", wav])
        try:
            audio, sr = sf.read(wav, dtype="float32", always_2d=False)
        except Exception as exc:
            raise FliteError(f"flite wrote no readable audio for {text!r}: {exc}") from exc
    if audio.ndim != 1 or audio.size == 0 or not np.all(np.isfinite(audio)):
        raise FliteError(f"flite produced no usable audio for {text!r} with voice {voice!r}")
    segs = _segments(out)
    if not segs:
        raise FliteError(f"flite printed no segment timings for {text!r}")
    duration = audio.size / sr
    # The last segment (the closing pause) ends with the audio: flite prints it up to
    # 0.11 s past the samples it writes (kal), or short of them by rounding.
    segs[-1] = (segs[-1][0], duration)
    phonemes = phonemes_from_segments(segs)
    spans = words_from_counts(phonemes, words, lambda w: _phone_count(voice, w))
    return Utterance(audio=audio, sample_rate=int(sr), phonemes=phonemes, words=spans)
