"""The ARPAbet engines: ARPAbet -> espeak timelines (arpabet), flite and Festival synthesis, engine dispatch.

flite tests skip where the ``flite`` program is missing, Festival tests where
festival or its voices are; each synthesis runs once per module (fixtures).
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from navir_avsr.speech.arpabet import (
    ARPABET_TO_ESPEAK,
    PAUSES,
    phonemes_from_segments,
    to_espeak,
    words_from_counts,
    words_from_ends,
)
from navir_avsr.speech.engines import ENGINES, HELDOUT_ENGINES, TRAINING_ENGINES, synthesize_speaker
from navir_avsr.speech.errors import SynthesisError
from navir_avsr.speech.speakers import Face, Speaker
from navir_avsr.speech.tts import Phoneme
from navir_avsr.speech.visemes import viseme_of

SENTENCE = "move the blue cube into the box"
HAVE_FLITE = shutil.which("flite") is not None
needs_flite = pytest.mark.skipif(not HAVE_FLITE, reason="flite is not installed (apt-get install flite)")


def _festival_voices() -> tuple[str, ...]:
    if shutil.which("festival") is None:
        return ()
    from navir_avsr.speech.festival import festival_voices_installed

    return festival_voices_installed()


FESTIVAL_VOICES_HERE = _festival_voices()
needs_festival = pytest.mark.skipif(not FESTIVAL_VOICES_HERE, reason="festival or its voices are not installed")


def median_f0(audio: np.ndarray, sr: int, fmin: float = 50.0, fmax: float = 400.0) -> float:
    """Median F0 (Hz) over the clearly voiced 40 ms frames, by autocorrelation."""
    a = np.asarray(audio, dtype=np.float64)
    n, hop = int(0.04 * sr), int(0.01 * sr)
    lo, hi = int(sr / fmax), int(sr / fmin)
    level = np.mean(a * a)
    f0s = []
    for s in range(0, a.size - n, hop):
        x = a[s:s + n] - a[s:s + n].mean()
        if np.mean(x * x) < 0.1 * level:
            continue  # silence and weak consonants
        r = np.correlate(x, x, "full")[n - 1:]
        lag = lo + int(np.argmax(r[lo:hi]))
        if r[lag] > 0.5 * r[0]:  # periodic enough to be voiced
            f0s.append(sr / lag)
    assert len(f0s) >= 10, "too few voiced frames to measure F0"
    return float(np.median(f0s))


def check_timeline(utt, words: list[str]) -> None:
    """Phones contiguous inside the audio; one ordered word span per word, each inside the audio."""
    duration = utt.audio.size / utt.sample_rate
    ph = utt.phonemes
    assert ph and ph[0].start >= 0.0 and ph[-1].end <= duration + 1e-6
    for a, b in zip(ph, ph[1:]):
        assert a.start < a.end and abs(a.end - b.start) < 1e-9
    assert [w.word for w in utt.words] == words
    for w in utt.words:
        assert 0.0 <= w.start < w.end <= duration + 1e-6
    for a, b in zip(utt.words, utt.words[1:]):
        assert a.end <= b.start + 1e-9
    speech = [p for p in ph if p.symbol != "_"]
    assert utt.words[0].start == pytest.approx(speech[0].start) and utt.words[-1].end == pytest.approx(speech[-1].end)


# --- ARPAbet ---------------------------------------------------------------------------------

def test_every_mapped_phone_has_its_own_viseme_not_the_neutral_fallback():
    from navir_avsr.speech import visemes

    for arpa, esp in ARPABET_TO_ESPEAK.items():
        # The exact mnemonic is a table key (a longest-prefix fallback would hide a wrong mapping)...
        assert esp in visemes._TABLE, f"{arpa} -> {esp!r} is not a viseme-table key"
        # ...so the lips never fall back to the neutral vowel, stressed or not.
        for sym in (esp, "'" + esp, "," + esp):
            assert all(v.name != "neutral" for v in viseme_of(sym)), (arpa, sym)


def test_to_espeak_strips_stress_digits_and_case_and_maps_pauses():
    assert to_espeak("AH0") == to_espeak("ah1") == to_espeak("ah") == ARPABET_TO_ESPEAK["ah"]
    assert to_espeak("IY2") == ARPABET_TO_ESPEAK["iy"]
    for p in PAUSES:
        assert to_espeak(p) == "_"
    with pytest.raises(SynthesisError, match="unknown ARPAbet"):
        to_espeak("qq")


def test_phonemes_from_segments_are_contiguous_from_the_start_and_drop_empty_segments():
    segs = [("pau", 0.1), ("m", 0.2), ("uw", 0.2), ("v", 0.35), ("pau", 0.5)]
    ph = phonemes_from_segments(segs, start=0.05)
    assert [p.symbol for p in ph] == ["_", "m", "v", "_"]  # the zero-length uw is gone
    assert ph[0].start == 0.05
    assert [p.end for p in ph] == [0.1, 0.2, 0.35, 0.5]
    for a, b in zip(ph, ph[1:]):
        assert a.end == b.start


def _timeline(symbols: str, step: float = 0.1) -> tuple[Phoneme, ...]:
    return tuple(Phoneme(s, i * step, (i + 1) * step) for i, s in enumerate(symbols.split()))


def test_words_from_counts_give_each_word_its_phones_and_no_pause():
    ph = _timeline("_ g oU _ h oU m _")  # "go" (2), a pause, "home" (3)
    spans = words_from_counts(ph, ["go", "home"], {"go": 2, "home": 3}.__getitem__)
    assert [s.word for s in spans] == ["go", "home"]
    assert (spans[0].start, spans[0].end) == pytest.approx((0.1, 0.3))
    assert (spans[1].start, spans[1].end) == pytest.approx((0.4, 0.7))  # the pause at 0.3-0.4 is nobody's


def test_words_from_counts_that_do_not_add_up_still_cover_every_speech_phone():
    ph = _timeline("_ a b c d e f _")
    speech = [p for p in ph if p.symbol != "_"]
    # Too few: the last word takes the rest.
    few = words_from_counts(ph, ["x", "y", "z"], lambda w: 1)
    assert few[-1].start == pytest.approx(speech[2].start) and few[-1].end == pytest.approx(speech[-1].end)
    # Too many: every word an equal share, still in order and inside the speech.
    many = words_from_counts(ph, ["x", "y", "z"], lambda w: 5)
    for spans in (few, many):
        assert [s.word for s in spans] == ["x", "y", "z"]
        assert spans[0].start == pytest.approx(speech[0].start) and spans[-1].end == pytest.approx(speech[-1].end)
        for a, b in zip(spans, spans[1:]):
            assert a.start < a.end <= b.start + 1e-9
    assert [round((s.end - s.start) / 0.1) for s in many] == [2, 2, 2]


def test_words_from_counts_refuses_a_timeline_without_speech():
    with pytest.raises(SynthesisError):
        words_from_counts(_timeline("_ _"), ["go"], lambda w: 1)


def test_words_from_ends_splits_at_the_engine_word_ends():
    ph = _timeline("_ g oU h oU m _")
    spans = words_from_ends(ph, ["go", "home"], [0.3, 0.6])
    assert [(s.word, round(s.start, 6), round(s.end, 6)) for s in spans] == [("go", 0.1, 0.3), ("home", 0.3, 0.6)]
    with pytest.raises(SynthesisError, match="reported 1 words for 2"):
        words_from_ends(ph, ["go", "home"], [0.6])
    with pytest.raises(SynthesisError, match="no phones"):
        words_from_ends(ph, ["go", "home"], [0.6, 0.6])  # "go" swallowed every phone


# --- engines -----------------------------------------------------------------------------------

def test_festival_is_held_out_of_training():
    assert "festival" in ENGINES and "festival" not in TRAINING_ENGINES
    assert HELDOUT_ENGINES == tuple(e for e in ENGINES if e not in TRAINING_ENGINES)
    assert set(TRAINING_ENGINES) | set(HELDOUT_ENGINES) == set(ENGINES)


def _speaker(engine: str, variant: str, rate: int = 175, pitch: int = 50) -> Speaker:
    return Speaker(id=f"test-{engine}-{variant}", accent="en-us", variant=variant, pitch=pitch, rate=rate,
                   pitch_range=50, face=Face(), engine=engine)


def test_a_speaker_of_an_unknown_engine_is_refused():
    with pytest.raises(ValueError, match="unknown speech engine"):
        synthesize_speaker(["go", "home"], _speaker("sapi", "david"))


def test_missing_flite_and_festival_binaries_raise_their_errors(monkeypatch, tmp_path):
    from navir_avsr.speech.festival import FestivalError, festival_voices_installed, synthesize_festival
    from navir_avsr.speech.flite import FliteError, synthesize_flite

    monkeypatch.delenv("NAVIR_FLITE", raising=False)
    monkeypatch.delenv("NAVIR_FESTIVAL", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(FliteError, match="not installed"):
        synthesize_flite("go home", "slt")
    with pytest.raises(FestivalError, match="not installed"):
        synthesize_festival("go home", "ked_diphone")
    assert festival_voices_installed() == ()
    assert issubclass(FliteError, SynthesisError) and issubclass(FestivalError, SynthesisError)


# --- flite -------------------------------------------------------------------------------------

def test_flite_refuses_bad_voices_parameters_and_text():
    from navir_avsr.speech.flite import FliteError, synthesize_flite

    with pytest.raises(FliteError, match="unknown flite voice"):
        synthesize_flite("go home", "awb_time")  # installed, but only speaks clock times
    for kw in ({"rate": 20}, {"rate": 900}, {"pitch": -1}, {"pitch": 100}, {"pitch_range": 120}):
        with pytest.raises(FliteError, match="out of range"):
            synthesize_flite("go home", "slt", **kw)
    with pytest.raises(FliteError, match="empty"):
        synthesize_flite("   ", "slt")


@pytest.fixture(scope="module")
def slt():
    """slt at three pitches and two rates, and the default said twice."""
    if not HAVE_FLITE:
        pytest.skip("flite is not installed")
    from navir_avsr.speech.flite import synthesize_flite

    return {
        "a": synthesize_flite(SENTENCE, "slt"),
        "b": synthesize_flite(SENTENCE, "slt"),
        "slow": synthesize_flite(SENTENCE, "slt", rate=130),
        "fast": synthesize_flite(SENTENCE, "slt", rate=230),
    }


@needs_flite
def test_flite_is_deterministic(slt):
    a, b = slt["a"], slt["b"]
    assert a.sample_rate == b.sample_rate
    np.testing.assert_array_equal(a.audio, b.audio)
    assert a.phonemes == b.phonemes and a.words == b.words


@needs_flite
def test_flite_timeline_has_one_ordered_word_span_per_word_inside_the_audio(slt):
    for utt in slt.values():
        check_timeline(utt, SENTENCE.split())
        assert utt.audio.dtype == np.float32 and np.all(np.isfinite(utt.audio))


@needs_flite
def test_flite_rate_changes_the_duration_of_the_speech(slt):
    def speech_s(u):
        return u.words[-1].end - u.words[0].start

    ratio = speech_s(slt["slow"]) / speech_s(slt["fast"])
    assert ratio == pytest.approx(230 / 130, rel=0.15)
    assert speech_s(slt["slow"]) > speech_s(slt["a"]) > speech_s(slt["fast"])


@needs_flite
@pytest.mark.parametrize("voice", [
    "kal", "kal16", "awb", "slt",
    pytest.param("rms", marks=pytest.mark.xfail(
        strict=True, reason="flite's rms voice draws F0 from its SPAM model, which ignores int_f0_target_mean")),
])
def test_flite_pitch_moves_f0_as_documented(voice):
    from navir_avsr.speech.flite import NATIVE_F0, synthesize_flite

    low, high = (synthesize_flite("go above the white ball", voice, pitch=p) for p in (15, 85))
    f_low, f_high = (median_f0(u.audio, u.sample_rate) for u in (low, high))
    # Each 50 steps move F0 half an octave: 15 -> 85 is 0.7 octaves...
    assert math.log2(f_high / f_low) == pytest.approx(0.7, abs=0.2)
    # ...about the voice's own F0 (pitch 50), halfway between in octaves.
    assert math.sqrt(f_low * f_high) == pytest.approx(NATIVE_F0[voice], rel=0.12)


@needs_flite
def test_kal_at_8_khz_is_resampled_and_gets_lips_through_speak():
    from navir_avsr.speech import speak
    from navir_avsr.speech.flite import synthesize_flite
    from navir_avsr.speech.speakers import PAD_RANGE_S

    raw = synthesize_flite("go home", "kal")
    assert raw.sample_rate == 8000  # the premise: kal is an 8 kHz voice
    clip = speak("go home", _speaker("flite", "kal"), seed=3)
    assert clip.sample_rate == 16000 and clip.meta["engine"] == "flite" and clip.meta["voice"] == "flite:kal"
    duration = clip.audio.size / clip.sample_rate
    # The speech keeps its length at the new rate: only the two pads are added.
    extra = duration - raw.audio.size / raw.sample_rate
    assert 2 * PAD_RANGE_S[0] - 0.01 <= extra <= 2 * PAD_RANGE_S[1] + 0.01
    assert clip.frames.shape[0] == math.ceil(duration * clip.fps - 1e-9)
    assert [w.word for w in clip.words] == ["go", "home"]
    assert all(0 <= w.start < w.end <= duration for w in clip.words)
    # The lips move: frames inside the speech differ from each other.
    f0, f1 = (int(clip.words[0].start * clip.fps), int(clip.words[-1].end * clip.fps))
    assert np.ptp(clip.frames[f0:f1].astype(np.float32).mean(axis=(1, 2))) > 1.0


# --- festival ----------------------------------------------------------------------------------

def test_festival_refuses_bad_voices_text_and_rates():
    from navir_avsr.speech.festival import FestivalError, synthesize_festival

    with pytest.raises(FestivalError, match="unknown festival voice"):
        synthesize_festival("go home", "kal")
    for text in ("", 'go "home', "go home!"):
        with pytest.raises(FestivalError, match="plain words"):
            synthesize_festival(text, "ked_diphone")
    for rate in (0, -100, 5000):
        with pytest.raises(FestivalError, match="rate"):
            synthesize_festival("go home", "ked_diphone", rate=rate)


@pytest.fixture(scope="module")
def festival_utts():
    """ked_diphone through a festival Speaker; the HTS voice (tempo set another way) slow and fast."""
    if not FESTIVAL_VOICES_HERE:
        pytest.skip("festival or its voices are not installed")
    from navir_avsr.speech.festival import synthesize_festival

    out = {}
    if "ked_diphone" in FESTIVAL_VOICES_HERE:
        out["ked"] = synthesize_speaker(SENTENCE.split(), _speaker("festival", "ked_diphone", rate=130))
    if "cmu_us_slt_arctic_hts" in FESTIVAL_VOICES_HERE:
        out["hts_slow"] = synthesize_festival(SENTENCE, "cmu_us_slt_arctic_hts", rate=130)
        out["hts_fast"] = synthesize_festival(SENTENCE, "cmu_us_slt_arctic_hts", rate=230)
    return out


@needs_festival
def test_festival_timeline_has_one_ordered_word_span_per_word_inside_the_audio(festival_utts):
    assert festival_utts
    for utt in festival_utts.values():
        check_timeline(utt, SENTENCE.split())


@needs_festival
def test_festival_rate_changes_the_duration_of_the_hts_voice_too(festival_utts):
    if "hts_slow" not in festival_utts:
        pytest.skip("festival voice cmu_us_slt_arctic_hts is not installed")
    slow, fast = festival_utts["hts_slow"], festival_utts["hts_fast"]
    ratio = (slow.words[-1].end - slow.words[0].start) / (fast.words[-1].end - fast.words[0].start)
    assert ratio == pytest.approx(230 / 130, rel=0.15)
    assert slow.audio.size / slow.sample_rate > fast.audio.size / fast.sample_rate
