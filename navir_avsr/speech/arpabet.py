"""Timelines from ARPAbet engines (flite, festival) in the form the lip renderer reads.

flite and festival label their segments with the CMU/ARPAbet phone set
(``aa``, ``dh``, ``pau``...) and report each segment's *end* time.  The lip
renderer's viseme table (:mod:`.visemes`) is written for espeak mnemonics,
so each ARPAbet phone is mapped to the espeak mnemonic of the same sound
(:data:`ARPABET_TO_ESPEAK`) and the segments become :class:`~.tts.Phoneme`
spans.  Word spans come from the phones: each word owns as many non-pause
phones as it has (the engine's own word ends where it reports them, else the
phone count of the word said alone).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from navir_avsr.media.clip import WordSpan

from .errors import SynthesisError
from .tts import Phoneme

__all__ = ["ARPABET_TO_ESPEAK", "to_espeak", "phonemes_from_segments", "words_from_counts", "words_from_ends",
           "PAUSES"]

#: ARPAbet (CMU dictionary, lower case, stress digits removed) -> espeak English mnemonic.
ARPABET_TO_ESPEAK: dict[str, str] = {
    "aa": "A:", "ae": "a", "ah": "V", "ao": "O:", "aw": "aU", "ax": "@", "axr": "3", "ay": "aI",
    "b": "b", "ch": "tS", "d": "d", "dh": "D", "dx": "t#", "eh": "E", "el": "@L", "em": "m", "en": "n",
    "er": "3:", "ey": "eI", "f": "f", "g": "g", "hh": "h", "hv": "h", "ih": "I", "ix": "I2", "iy": "i:",
    "jh": "dZ", "k": "k", "l": "l", "m": "m", "n": "n", "ng": "N", "nx": "n", "ow": "oU", "oy": "OI",
    "p": "p", "r": "r", "s": "s", "sh": "S", "t": "t", "th": "T", "uh": "U", "uw": "u:", "ux": "u:",
    "v": "v", "w": "w", "wh": "w", "y": "j", "z": "z", "zh": "Z",
}
#: Segment labels that are silence, not speech.
PAUSES = frozenset({"pau", "h#", "sil", "brth", "#"})


def to_espeak(phone: str) -> str:
    """The espeak mnemonic of an ARPAbet phone (``_`` for a pause).

    Raises:
        SynthesisError: a phone outside ARPAbet (an engine speaking another phone set).
    """
    p = phone.strip().lower().rstrip("012")
    if p in PAUSES:
        return "_"
    try:
        return ARPABET_TO_ESPEAK[p]
    except KeyError:
        raise SynthesisError(f"unknown ARPAbet phone {phone!r}") from None


def phonemes_from_segments(segments: Sequence[tuple[str, float]], start: float = 0.0) -> tuple[Phoneme, ...]:
    """``(phone, end time)`` segments, in order, as espeak-mnemonic :class:`Phoneme` spans."""
    out, t = [], float(start)
    for phone, end in segments:
        end = float(end)
        if end > t:
            out.append(Phoneme(to_espeak(phone), t, end))
            t = end
    return tuple(out)


def words_from_counts(phonemes: Sequence[Phoneme], words: Sequence[str],
                      count: Callable[[str], int]) -> tuple[WordSpan, ...]:
    """Word spans: word i owns the next ``count(word)`` speech phones (pauses belong to no word).

    When the counts do not add up to the phones (a post-lexical rule added or
    dropped one), the last word takes the rest, or every word takes an equal share.
    """
    speech = [p for p in phonemes if p.symbol != "_"]
    if not speech:
        raise SynthesisError("the engine produced no speech phones")
    counts = [max(1, int(count(w))) for w in words]
    if sum(counts) != len(speech):
        if sum(counts[:-1]) < len(speech):
            counts[-1] = len(speech) - sum(counts[:-1])
        else:
            share = len(speech) / len(words)
            edges = [round(share * i) for i in range(len(words) + 1)]
            counts = [max(1, edges[i + 1] - edges[i]) for i in range(len(words))]
    spans, k = [], 0
    for w, n in zip(words, counts):
        own = speech[k:k + n] or speech[-1:]
        spans.append(WordSpan(w, own[0].start, own[-1].end))
        k += n
    return tuple(spans)


def words_from_ends(phonemes: Sequence[Phoneme], words: Sequence[str], ends: Sequence[float]) -> tuple[WordSpan, ...]:
    """Word spans from the engine's word end times: word i spans its speech phones up to ``ends[i]``."""
    if len(ends) != len(words):
        raise SynthesisError(f"the engine reported {len(ends)} words for {len(words)}: {' '.join(words)!r}")
    speech = [p for p in phonemes if p.symbol != "_"]
    spans, k = [], 0
    for w, e in zip(words, ends):
        own = []
        while k < len(speech) and speech[k].end <= e + 1e-6:
            own.append(speech[k])
            k += 1
        if not own:
            raise SynthesisError(f"the engine gave the word {w!r} no phones")
        spans.append(WordSpan(w, own[0].start, own[-1].end))
    return tuple(spans)
