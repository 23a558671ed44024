"""From a phoneme timeline to smooth articulator trajectories (the visible speech).

Each espeak phoneme maps to a viseme: targets for six articulatory parameters
(:data:`PARAMS`) and, per parameter, how strongly the phoneme insists on its
target.  Co-articulation follows Cohen & Massaro's dominance model: every
segment exerts a dominance that is flat over its own span and decays
exponentially outside it; a parameter at time t is the dominance-weighted mean
of all segments' targets.  Bilabials dominate the lip opening strongly (the
lips must meet), so they close even between open vowels, while e.g. /h/ and
schwa barely pull and take their neighbours' shape; lip rounding of /u:/ or
/w/ spreads into the neighbouring consonants as it does in real speech.  A
zero-phase critically damped filter then stands for the inertia of the jaw and
lips, so nothing jumps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from navir_avsr.media.spec import FPS

from .speakers import Face
from .tts import Phoneme, base_symbol, is_pause

__all__ = ["PARAMS", "Viseme", "viseme_of", "trajectory", "mouth_opening", "frame_times"]

#: Articulatory parameters, all about 0..1: lip aperture (jaw included), lip
#: rounding/protrusion, lip spreading, lower lip tucked under the upper teeth
#: (f, v), teeth visibility, tongue tip visibility.
PARAMS: tuple[str, ...] = ("open", "round", "spread", "tuck", "teeth", "tongue")
OPEN, ROUND, SPREAD, TUCK, TEETH, TONGUE = range(6)


@dataclass(frozen=True)
class Viseme:
    """Targets and per-parameter dominance of one articulatory gesture.

    Attributes:
        name: viseme class.
        target: one value per :data:`PARAMS`.
        dominance: per parameter, how strongly the gesture pulls (1 = a vowel).
        rate: decay rate of the dominance outside the segment, 1/s.
    """

    name: str
    target: tuple[float, ...]
    dominance: tuple[float, ...]
    rate: float


def _v(name: str, open_: float, round_: float = 0.0, spread: float = 0.0, tuck: float = 0.0, teeth: float = 0.0,
       tongue: float = 0.0, *, d_open: float = 1.0, d_shape: float = 1.0, d_tuck: float | None = None,
       rate: float = 30.0) -> Viseme:
    d_tuck = d_shape if d_tuck is None else d_tuck
    return Viseme(name, (open_, round_, spread, tuck, teeth, tongue),
                  (d_open, d_shape, d_shape, d_tuck, d_shape, d_shape), rate)


# Consonant visemes.  Dominances: bilabial closure and labiodental tuck must be
# reached; velars and /h/ take the shape of their vowels.
_REST = _v("rest", 0.02, 0.0, 0.0, d_open=1.5, d_shape=1.0, rate=40.0)
_BILABIAL = _v("bilabial", 0.0, 0.1, 0.0, d_open=30.0, d_shape=0.3, rate=70.0)
_LABIODENTAL = _v("labiodental", 0.10, 0.0, 0.1, 1.0, 0.9, d_open=6.0, d_shape=0.8, d_tuck=10.0, rate=50.0)
_DENTAL = _v("dental", 0.22, 0.0, 0.15, 0.0, 0.7, 1.0, d_open=2.0, d_shape=2.0, rate=40.0)
_ALVEOLAR = _v("alveolar", 0.16, 0.0, 0.2, 0.0, 0.7, 0.2, d_open=1.5, d_shape=0.5, rate=40.0)
_SIBILANT = _v("sibilant", 0.10, 0.0, 0.35, 0.0, 1.0, 0.0, d_open=3.0, d_shape=1.5, rate=45.0)
_POSTALVEOLAR = _v("postalveolar", 0.16, 0.75, 0.0, 0.0, 0.8, 0.0, d_open=3.0, d_shape=3.0, rate=45.0)
_VELAR = _v("velar", 0.28, 0.0, 0.05, 0.0, 0.3, 0.0, d_open=0.6, d_shape=0.3, rate=35.0)
_GLOTTAL = _v("glottal", 0.35, 0.0, 0.0, d_open=0.2, d_shape=0.1, rate=25.0)
_W = _v("w", 0.08, 1.0, 0.0, d_open=4.0, d_shape=5.0, rate=35.0)
_R = _v("r", 0.18, 0.55, 0.0, 0.0, 0.3, d_open=1.5, d_shape=2.0, rate=35.0)
_J = _v("j", 0.14, 0.0, 0.6, 0.0, 0.6, d_open=1.5, d_shape=1.5, rate=35.0)
_L = _v("l", 0.24, 0.0, 0.1, 0.0, 0.5, 0.6, d_open=1.0, d_shape=0.6, rate=35.0)


def _vowel(name: str, open_: float, round_: float = 0.0, spread: float = 0.0, teeth: float = 0.3) -> Viseme:
    return _v(name, open_, round_, spread, 0.0, teeth, 0.0, d_open=1.0, d_shape=1.0, rate=18.0)


_V_I = _vowel("i", 0.30, 0.0, 0.85, 0.8)
_V_IH = _vowel("I", 0.36, 0.0, 0.55, 0.6)
_V_E = _vowel("E", 0.55, 0.0, 0.45, 0.5)
_V_A = _vowel("a", 0.95, 0.0, 0.25, 0.3)
_V_AA = _vowel("A", 1.00, 0.1, 0.0, 0.2)
_V_SCHWA = _v("@", 0.42, 0.0, 0.1, 0.0, 0.3, d_open=0.5, d_shape=0.3, rate=18.0)
_V_UH = _vowel("V", 0.62, 0.0, 0.1, 0.3)
_V_ER = _vowel("3", 0.45, 0.3, 0.0, 0.3)
_V_O = _vowel("O", 0.72, 0.65, 0.0, 0.2)
_V_OH = _vowel("o", 0.55, 0.75, 0.0, 0.2)
_V_U = _vowel("U", 0.30, 0.8, 0.0, 0.1)
_V_UU = _vowel("u", 0.22, 1.0, 0.0, 0.1)

# espeak English mnemonic -> one viseme, or several for diphthongs (equal shares
# of the span, glide included).
_TABLE: dict[str, tuple[Viseme, ...]] = {
    "p": (_BILABIAL,), "b": (_BILABIAL,), "m": (_BILABIAL,),
    "f": (_LABIODENTAL,), "v": (_LABIODENTAL,),
    "T": (_DENTAL,), "D": (_DENTAL,),
    "t": (_ALVEOLAR,), "d": (_ALVEOLAR,), "n": (_ALVEOLAR,), "t#": (_ALVEOLAR,), "t2": (_ALVEOLAR,),
    "t[": (_ALVEOLAR,), "d#": (_ALVEOLAR,), "n-": (_ALVEOLAR,),
    "s": (_SIBILANT,), "z": (_SIBILANT,),
    "S": (_POSTALVEOLAR,), "Z": (_POSTALVEOLAR,), "tS": (_POSTALVEOLAR,), "dZ": (_POSTALVEOLAR,),
    "k": (_VELAR,), "g": (_VELAR,), "N": (_VELAR,), "x": (_VELAR,),
    "h": (_GLOTTAL,), "?": (_GLOTTAL,),
    "w": (_W,), "w#": (_W,), "r": (_R,), "r-": (_R,), "j": (_J,), "l": (_L,), "l/": (_L,), "l#": (_L,),
    "i:": (_V_I,), "i": (_V_I,), "I": (_V_IH,), "I2": (_V_IH,), "I#": (_V_IH,),
    "e": (_V_E,), "E": (_V_E,), "E2": (_V_E,),
    "a": (_V_A,), "a#": (_V_SCHWA,), "aa": (_V_A,), "a2": (_V_A,), "A:": (_V_AA,), "A": (_V_AA,),
    "@": (_V_SCHWA,), "@2": (_V_SCHWA,), "@5": (_V_SCHWA,), "@L": (_V_SCHWA, _L),
    "V": (_V_UH,), "VR": (_V_UH, _R), "3": (_V_ER,), "3:": (_V_ER,),
    "0": (_V_O,), "O": (_V_O,), "O:": (_V_O,), "O@": (_V_O, _V_SCHWA), "o@": (_V_OH, _V_SCHWA),
    "oU": (_V_OH, _V_U), "o": (_V_OH,), "U": (_V_U,), "u:": (_V_UU,), "U@": (_V_U, _V_SCHWA),
    "aI": (_V_A, _V_IH), "aI2": (_V_UH, _V_IH), "aU": (_V_A, _V_U), "eI": (_V_E, _V_IH), "OI": (_V_O, _V_IH),
    "i@": (_V_I, _V_SCHWA), "e@": (_V_E, _V_SCHWA), "A@": (_V_AA, _V_SCHWA), "aI@": (_V_A, _V_IH, _V_SCHWA),
    "aU@": (_V_A, _V_U, _V_SCHWA), "i@3": (_V_I, _V_SCHWA),
}
_NEUTRAL = _vowel("neutral", 0.35, 0.0, 0.1)


def viseme_of(symbol: str) -> tuple[Viseme, ...]:
    """The viseme(s) of an espeak phoneme mnemonic (stress marks ignored).

    Unknown mnemonics fall back to the longest known prefix, then to a neutral vowel.
    """
    if is_pause(symbol):
        return (_REST,)
    s = base_symbol(symbol)
    for n in range(len(s), 0, -1):
        if s[:n] in _TABLE:
            return _TABLE[s[:n]]
    return (_NEUTRAL,)


def frame_times(n_frames: int, fps: float) -> np.ndarray:
    """Centre time of each video frame, seconds."""
    return (np.arange(n_frames) + 0.5) / fps


def _segments(phonemes: Sequence[Phoneme], face: Face):
    """Centres, half-plateaus, decay rates, targets and dominances of all segments."""
    c, h, r, tgt, dom = [], [], [], [], []
    for ph in phonemes:
        vis = viseme_of(ph.symbol)
        stress = ph.symbol[:1]
        span = (ph.end - ph.start) / len(vis)
        for k, v in enumerate(vis):
            a = ph.start + k * span
            c.append(a + span / 2)
            # Flat over the middle of its span, then decays; a lip closure holds for all of it.
            h.append((0.5 if v is _BILABIAL else 0.4) * span)
            r.append(v.rate / face.coarticulation)
            t = np.array(v.target)
            d = np.array(v.dominance)
            if v.name not in ("rest",) and v.rate < 25:  # vowels: stress opens the jaw and insists
                t[OPEN] *= 1.15 if stress == "'" else (1.0 if stress == "," else 0.85)
                d = d * (1.3 if stress == "'" else 1.0)
            tgt.append(t)
            dom.append(d)
    # The mouth rests before the first and after the last phone.
    t0 = phonemes[0].start if phonemes else 0.0
    t1 = phonemes[-1].end if phonemes else 0.0
    for centre in (t0 - 50.0, t1 + 50.0):
        c.append(centre)
        h.append(50.0)
        r.append(_REST.rate)
        tgt.append(np.array(_REST.target))
        dom.append(np.array(_REST.dominance))
    return np.array(c), np.array(h), np.array(r), np.array(tgt), np.array(dom)


_INNER_RATE = 200.0  # Hz: the trajectories are integrated at 5 ms steps
_TAU = 0.012  # s: time constant of the articulators' critically damped response


def _critically_damped(x: np.ndarray, tau: float, rate: float) -> np.ndarray:
    """Zero-phase critically damped smoothing along axis 0 (forward then backward pass)."""
    from scipy.signal import lfilter, lfilter_zi

    a = np.exp(-1.0 / (tau * rate))
    # Two equal real poles = critical damping: no overshoot; unit gain at DC.
    b_coef, a_coef = np.array([(1 - a) ** 2]), np.array([1.0, -2 * a, a * a])
    zi = lfilter_zi(b_coef, a_coef)
    y = x
    for _ in range(2):  # forward, then backward: the delays cancel
        y = lfilter(b_coef, a_coef, y, axis=0, zi=zi[:, None] * y[:1])[0][::-1]
    return y


def trajectory(phonemes: Sequence[Phoneme], times: np.ndarray, face: Face) -> np.ndarray:
    """Articulatory parameters at ``times`` (seconds), shape (len(times), len(PARAMS)).

    The face's ``lead`` shifts the lips ahead of the sound, ``coarticulation``
    widens each gesture's reach, ``articulation``, ``rounding`` and ``jaw``
    scale the movements.
    """
    times = np.asarray(times, dtype=np.float64)
    if times.size == 0:
        return np.zeros((0, len(PARAMS)))
    c, h, r, tgt, dom = _segments(phonemes, face)
    t_lo, t_hi = float(times.min()) - 0.1, float(times.max()) + 0.1
    inner = np.arange(t_lo, t_hi + 1.0 / _INNER_RATE, 1.0 / _INNER_RATE) + face.lead
    dist = np.maximum(np.abs(inner[:, None] - c[None, :]) - h[None, :], 0.0)  # (N, S)
    w = np.exp(-dist * r[None, :])[:, :, None] * dom[None, :, :]  # (N, S, P)
    params = (w * tgt[None]).sum(1) / np.maximum(w.sum(1), 1e-12)
    params = _critically_damped(params, _TAU, _INNER_RATE)
    out = np.stack([np.interp(times, inner - face.lead, params[:, k]) for k in range(params.shape[1])], axis=1)
    out[:, OPEN] *= face.articulation * face.jaw
    out[:, ROUND] *= face.rounding * face.articulation
    out[:, SPREAD] *= face.rounding * face.articulation
    return np.clip(out, 0.0, 1.3)


def mouth_opening(phonemes: Sequence[Phoneme], n_frames: int, face: Face, fps: float = FPS) -> np.ndarray:
    """Lip aperture per video frame (0 = lips together), the quantity the renderer draws."""
    return trajectory(phonemes, frame_times(n_frames, fps), face)[:, OPEN]
