"""Festival (Debian's ``festival`` and ``festvox-*`` voices): the engine kept out of training.

Festival is the held-out synthesizer of the unseen-engine check
(``bench/heldout_engine.py``): no recipe trains on it, so its voices measure
how the recognizer does on speech of a kind it never heard.  Its voices
(``ked_diphone``, ``kal_diphone``, ``cmu_us_slt_arctic_hts``) are diphone
concatenation and HMM synthesis.  Note that flite's ``kal``/``kal16`` voices,
which training does hear, are built from the same diphone recordings as
``kal_diphone``, and flite's ``slt`` from the same speaker's recordings as
``cmu_us_slt_arctic_hts`` (by another method): only ``ked_diphone`` is a
speaker training never heard at all, so the bench reports each voice apart.

One ``festival -b`` run per utterance (about 0.3 s) writes the wave, the
segment end times and the word end times, so lips can be drawn too.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile

import numpy as np

from .arpabet import phonemes_from_segments, words_from_ends
from .errors import SynthesisError
from .tts import Utterance

__all__ = ["FestivalError", "FESTIVAL_VOICES", "festival_binary", "festival_voices_installed", "synthesize_festival"]


class FestivalError(SynthesisError):
    """Festival or a voice is not installed, or it failed on a text."""


#: English voices of Debian's festvox packages (festvox-kdlpc16k, -kallpc16k, -us-slt-hts).
FESTIVAL_VOICES: tuple[str, ...] = ("ked_diphone", "kal_diphone", "cmu_us_slt_arctic_hts")
_NOMINAL_WPM = 175.0
_TIMEOUT_S = 60.0


def festival_binary() -> str:
    """Path of the ``festival`` program (``$NAVIR_FESTIVAL`` or the PATH).

    Raises:
        FestivalError: festival is not installed (``apt-get install festival festvox-kdlpc16k``).
    """
    path = os.environ.get("NAVIR_FESTIVAL") or shutil.which("festival")
    if not path:
        raise FestivalError("festival is not installed: apt-get install festival festvox-kdlpc16k")
    return path


def festival_voices_installed() -> tuple[str, ...]:
    """The voices of :data:`FESTIVAL_VOICES` that this machine has (empty without festival)."""
    try:
        binary = festival_binary()
    except FestivalError:
        return ()
    script = "(print (voice.list))"
    try:
        out = subprocess.run([binary, "--pipe"], input=script, capture_output=True, text=True,
                             timeout=_TIMEOUT_S).stdout
    except (OSError, subprocess.TimeoutExpired):
        return ()
    have = set(out.replace("(", " ").replace(")", " ").split())
    return tuple(v for v in FESTIVAL_VOICES if v in have)


def _read_labels(path: str) -> list[tuple[str, float]]:
    """An ESPS label file (``utt.save.segs``/``utt.save.words``): (label, end time) after the ``#`` line."""
    out, body = [], False
    with open(path) as f:
        for line in f:
            if not body:
                body = line.strip() == "#"
                continue
            parts = line.split()
            if len(parts) >= 3:
                out.append((parts[2], float(parts[0])))
    return out


def synthesize_festival(text: str, voice: str, *, rate: int = 175) -> Utterance:
    """Speak ``text`` with a Festival voice; audio with the engine's phone and word timeline.

    Args:
        text: words separated by spaces (letters and digits only).
        voice: one of :data:`FESTIVAL_VOICES`.
        rate: words per minute on espeak's scale (175 = the voice's own tempo).

    Raises:
        FestivalError: festival or the voice missing, bad text, a rate out of range or a failed synthesis.
    """
    import soundfile as sf

    if voice not in FESTIVAL_VOICES:
        raise FestivalError(f"unknown festival voice {voice!r}; expected one of {FESTIVAL_VOICES}")
    words = text.split()
    if not words or not all(w.isalnum() for w in words):
        raise FestivalError(f"festival text must be plain words, got {text!r}")
    if not 40 <= rate <= 500:
        raise FestivalError(f"festival rate out of range: {rate} (40-500 words per minute)")
    stretch = _NOMINAL_WPM / float(rate)
    with tempfile.TemporaryDirectory(prefix="navir-festival-") as tmp:
        wav, segs, wds = (os.path.join(tmp, n) for n in ("u.wav", "u.segs", "u.words"))
        # HTS voices ignore Duration_Stretch: their tempo is hts_engine's speed (-r, > 1 faster).
        speed = (f"(set! hts_engine_params (append hts_engine_params (list (list \"-r\" {1.0 / stretch:.4f}))))\n"
                 if voice.endswith("_hts") else "")
        script = (f"(voice_{voice})\n{speed}(Parameter.set 'Duration_Stretch {stretch:.4f})\n"
                  f"(set! u (utt.synth (Utterance Text \"{' '.join(words)}\")))\n"
                  f"(utt.save.wave u \"{wav}\" 'riff)\n(utt.save.segs u \"{segs}\")\n(utt.save.words u \"{wds}\")\n")
        try:
            done = subprocess.run([festival_binary(), "--pipe"], input=script, capture_output=True, text=True,
                                  timeout=_TIMEOUT_S)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise FestivalError(f"festival failed to run: {exc}") from exc
        if not (os.path.isfile(wav) and os.path.isfile(segs) and os.path.isfile(wds)):
            raise FestivalError(f"festival wrote nothing for {text!r} with voice {voice!r} "
                                f"(is the voice installed?): {(done.stderr or done.stdout).strip()[:300]}")
        audio, sr = sf.read(wav, dtype="float32", always_2d=False)
        seg_list, word_list = _read_labels(segs), _read_labels(wds)
    if audio.ndim != 1 or audio.size == 0 or not np.all(np.isfinite(audio)):
        raise FestivalError(f"festival produced no usable audio for {text!r}")
    duration = audio.size / sr
    if seg_list:
        seg_list[-1] = (seg_list[-1][0], max(seg_list[-1][1], duration))
    phonemes = phonemes_from_segments(seg_list)
    spans = words_from_ends(phonemes, words, [e for _, e in word_list])
    return Utterance(audio=audio, sample_rate=int(sr), phonemes=phonemes, words=spans)
