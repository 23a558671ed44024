"""Listening and viewing conditions as a library: babble and coloured noise, rooms, camera faults.

The user-facing side (the env keywords and the command-line flags) is in
tests/agents/test_conditions_cli.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navir_avsr.media.clip import Clip, WordSpan
from navir_avsr.speech.camera import DEGRADATIONS, DEGRADE_META, check_degradation, degrade, degrade_clip
from navir_avsr.speech.noise import NOISE_NAMES, BabbleNoise, ColouredNoise, add_noise, noise_source
from navir_avsr.speech.noise.speech_like import babble_talkers
from navir_avsr.speech.room import (
    REVERB_META,
    RT60_RANGE,
    RoomError,
    add_reverb,
    check_rt60,
    reverberate,
    room_impulse_response,
)
from navir_avsr.speech.speakers import UNSEEN_ACCENTS, UNSEEN_VARIANTS, speaker_pool
from tests.avsr_helpers import lips, needs_flite, speechlike

SR = 16000


def _clip(seconds: float = 1.5) -> Clip:
    return Clip(audio=speechlike(seconds, SR), sample_rate=SR, frames=lips(seconds), fps=25.0,
                sentence="go home", words=(WordSpan("go", 0.2, 0.5), WordSpan("home", 0.5, 1.0)), speaker="s0",
                meta={"voice": "en-us+m3"})


# -- babble and coloured noise -----------------------------------------------------------
@pytest.fixture(scope="module")
def babble():
    # A small pool (8 utterances) keeps the synthesis to a second or so per split.
    return {split: BabbleNoise(split, pool_size=8) for split in ("train", "test")}


@needs_flite
def test_noise_names_cover_babble_and_colours():
    assert {"babble", "white", "pink", "machinery"} <= set(NOISE_NAMES)
    assert isinstance(noise_source("babble", "test"), BabbleNoise) and noise_source("babble", "test").split == "test"
    assert isinstance(noise_source("pink"), ColouredNoise)


@needs_flite
def test_babble_is_seeded_and_train_and_test_draws_differ(babble):
    n = 2 * SR
    a = babble["test"].sample(n, SR, np.random.default_rng(0))
    b = babble["test"].sample(n, SR, np.random.default_rng(0))
    assert a.dtype == np.float32 and a.shape == (n,) and np.all(np.isfinite(a)) and a.std() > 0
    assert np.array_equal(a, b)
    assert not np.allclose(a, babble["test"].sample(n, SR, np.random.default_rng(1)))
    train = babble["train"].sample(n, SR, np.random.default_rng(0))
    assert abs(np.corrcoef(a, train)[0, 1]) < 0.2  # same seed, other split: another mixture of other talkers


@needs_flite
def test_babble_is_speech_like_not_stationary(babble):
    """Talkers pause and stress: the 50 ms envelope of babble fluctuates far more than white noise's."""
    def envelope_spread(x):
        frames = x[: x.size // 800 * 800].reshape(-1, 800)
        return float(np.std(10 * np.log10(np.mean(frames.astype(np.float64) ** 2, axis=1) + 1e-12)))

    rng = np.random.default_rng(3)
    assert envelope_spread(babble["test"].sample(3 * SR, SR, rng)) > \
        3 * envelope_spread(ColouredNoise("white", "test").sample(3 * SR, SR, rng))


def test_babble_talkers_share_no_voice_with_unseen_speakers():
    unseen = speaker_pool("unseen", 8)
    unseen_voices = {s.voice for s in unseen}
    for split in ("train", "test"):
        talkers = babble_talkers(split, 96)
        assert len(talkers) >= 96
        espeak = [t for t in talkers if t.engine == "espeak"]
        assert espeak, "babble needs espeak talkers (flite may be missing)"
        assert not {t.accent for t in espeak} & set(UNSEEN_ACCENTS)
        assert not {t.variant for t in espeak} & set(UNSEEN_VARIANTS)
        assert not {t.voice for t in talkers} & unseen_voices
    assert not {t.id for t in babble_talkers("train", 96)} & {t.id for t in babble_talkers("test", 96)}


def _slope_db_per_octave(x: np.ndarray) -> float:
    from scipy.signal import welch

    f, p = welch(x.astype(np.float64), fs=SR, nperseg=4096)
    band = (f >= 125) & (f <= 4000)
    return float(np.polyfit(np.log2(f[band]), 10 * np.log10(p[band]), 1)[0])


@pytest.mark.parametrize("colour, slope", [("white", 0.0), ("pink", -10 * math.log10(2))])
def test_coloured_noise_spectrum_slope(colour, slope):
    src = ColouredNoise(colour, "test")
    x = src.sample(8 * SR, SR, np.random.default_rng(0))
    assert abs(_slope_db_per_octave(x) - slope) < 0.4
    assert np.array_equal(x, src.sample(8 * SR, SR, np.random.default_rng(0)))
    assert not np.allclose(x, ColouredNoise(colour, "train").sample(8 * SR, SR, np.random.default_rng(0)))


def test_unknown_colour_refused():
    with pytest.raises(ValueError, match="colour"):
        ColouredNoise("brown")


# -- rooms -------------------------------------------------------------------------------
def _decay_time(rir: np.ndarray) -> float:
    """RT60 estimated from the Schroeder backward integral: 3 x the time from -5 to -25 dB (T20)."""
    e = np.cumsum((rir.astype(np.float64) ** 2)[::-1])[::-1]
    db = 10 * np.log10(e / e[0] + 1e-30)
    return 3 * (int(np.argmax(db <= -25)) - int(np.argmax(db <= -5))) / SR


def test_longer_rt60_gives_a_longer_decay():
    for seed in (0, 1):
        short = _decay_time(room_impulse_response(0.2, np.random.default_rng(seed), SR, "test"))
        long = _decay_time(room_impulse_response(0.6, np.random.default_rng(seed), SR, "test"))
        assert long > 2 * short
        assert 0.1 < short < 0.3 and 0.4 < long < 0.9  # the decay measured is the RT60 asked for


@pytest.mark.parametrize("rt60", [RT60_RANGE[0], 0.1])
def test_short_rt60s_fit_a_room(rt60):
    """Short RT60s need a small room: the room shrinks until Sabine's absorption is at most 1."""
    rir = room_impulse_response(rt60, np.random.default_rng(0), SR, "test")
    assert rir.ndim == 1 and rir.size > 0 and np.all(np.isfinite(rir)) and np.abs(rir).max() > 0


def test_add_reverb_keeps_length_and_notes_the_rt60():
    clip = _clip()
    wet = add_reverb(clip, 0.6, np.random.default_rng(0), split="test")
    assert wet.audio.shape == clip.audio.shape and wet.audio.dtype == np.float32
    assert np.abs(wet.audio).max() <= 1.0 and not np.allclose(wet.audio, clip.audio, atol=1e-3)
    assert wet.frames is clip.frames and wet.words == clip.words and wet.noise is None
    assert wet.meta == {**clip.meta, REVERB_META: 0.6} and wet.record()["meta"][REVERB_META] == 0.6
    assert clip.meta == {"voice": "en-us+m3"}  # the input clip is untouched
    assert np.array_equal(add_reverb(clip, 0.6, np.random.default_rng(0), split="test").audio, wet.audio)
    assert not np.allclose(add_reverb(clip, 0.6, np.random.default_rng(0), split="train").audio, wet.audio)
    # The tail smears energy past the end of a word: more energy right after the speech stops.
    tail = slice(int(1.3 * SR), int(1.4 * SR))
    assert np.mean(wet.audio[tail] ** 2) > 2 * np.mean(clip.audio[tail] ** 2)
    rng = np.random.default_rng(0)
    assert add_reverb(clip, None, rng) is clip
    assert rng.integers(1 << 30) == np.random.default_rng(0).integers(1 << 30)  # dry draws nothing


def test_reverberate_cuts_to_the_input_length():
    rir = room_impulse_response(0.4, np.random.default_rng(2), SR)
    audio = speechlike(0.5, SR)
    assert reverberate(audio, rir).shape == audio.shape


@pytest.mark.parametrize("bad", [0.0, -1.0, RT60_RANGE[1] + 1, float("nan"), "long", None])
def test_bad_rt60_refused_before_any_draw(bad):
    with pytest.raises(RoomError, match="RT60"):
        check_rt60(bad)
    if bad is None:
        return  # add_reverb reads None as dry
    rng = np.random.default_rng(0)
    with pytest.raises(RoomError, match="RT60"):
        add_reverb(_clip(), bad, rng)
    assert rng.integers(1 << 30) == np.random.default_rng(0).integers(1 << 30)


def test_reverb_goes_on_clean_speech_before_the_noise():
    noisy = add_noise(_clip(), ColouredNoise("white", "test"), 0.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="clean clip"):
        add_reverb(noisy, 0.5, np.random.default_rng(0))
    wet = add_reverb(_clip(), 0.5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="already"):
        add_reverb(wet, 0.5, np.random.default_rng(0))
    mixed = add_noise(wet, ColouredNoise("white", "test"), 0.0, np.random.default_rng(0))
    assert mixed.meta[REVERB_META] == 0.5 and mixed.noise == "white" and mixed.snr_db == 0.0


# -- camera faults -----------------------------------------------------------------------
@pytest.fixture
def frames():
    return np.random.default_rng(7).integers(0, 256, (40, 44, 88), dtype=np.uint8)


@pytest.mark.parametrize("kind", DEGRADATIONS)
def test_degradations_keep_shape_dtype_and_are_seeded(frames, kind):
    out = degrade(frames, kind, np.random.default_rng(0))
    assert out.shape == frames.shape and out.dtype == np.uint8
    assert not np.array_equal(out, frames)
    assert np.array_equal(out, degrade(frames, kind, np.random.default_rng(0)))


def test_drop_repeats_the_last_frame_that_got_through():
    T = 60
    frames = np.repeat(np.arange(T, dtype=np.uint8)[:, None, None], 44, 1).repeat(88, 2)
    out = degrade(frames, "drop", np.random.default_rng(1))
    shown = out[:, 0, 0].astype(int)
    assert np.array_equal(out, frames[shown])  # every output frame is a whole input frame
    assert shown[0] == 0 and np.all(np.diff(shown) >= 0) and np.all(shown <= np.arange(T))
    dropped = 1 - len(np.unique(shown)) / T
    assert 0.15 < dropped < 0.7  # the nominal 40 %


def test_occlusion_is_one_constant_block_over_time(frames):
    out = degrade(frames, "occlusion", np.random.default_rng(2))
    changed = (out != frames).any(axis=0)
    ys, xs = np.nonzero(changed)
    block = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
    assert changed[block].all()  # a rectangle
    inside = out[:, block[0], block[1]]
    assert np.all(inside == inside[0, 0, 0])  # one grey level, the same in every frame
    assert np.array_equal(out[:, ~changed], frames[:, ~changed])  # nothing else touched
    assert 0.3 < changed.mean() < 0.5  # about 40 % of the crop


def test_blur_removes_high_frequencies(frames):
    def hf(x):
        x = x.astype(np.float64)
        return float(np.mean(np.diff(x, axis=2) ** 2) + np.mean(np.diff(x, axis=1) ** 2))

    out = degrade(frames, "blur", np.random.default_rng(0))
    assert hf(out) < 0.1 * hf(frames)
    assert abs(out.astype(float).mean() - frames.astype(float).mean()) < 3  # brightness kept


def test_unknown_degradation_refused(frames):
    for call in (lambda: check_degradation("smudge"), lambda: degrade(frames, "smudge", np.random.default_rng(0)),
                 lambda: degrade_clip(_clip(), "smudge", np.random.default_rng(0))):
        with pytest.raises(ValueError, match="smudge"):
            call()


def test_degrade_clip_changes_only_the_lips():
    clip = _clip()
    out = degrade_clip(clip, "occlusion", np.random.default_rng(0))
    assert out.audio is clip.audio and out.frames.shape == clip.frames.shape
    assert not np.array_equal(out.frames, clip.frames) and out.meta[DEGRADE_META] == "occlusion"
    assert np.array_equal(out.frames, degrade_clip(clip, "occlusion", np.random.default_rng(0)).frames)
    assert degrade_clip(clip, None, np.random.default_rng(0)) is clip


def test_frozen_and_lost_cameras_leave_nothing_of_the_lips():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (20, 44, 88), dtype=np.uint8)
    frozen = degrade(frames, "frozen", np.random.default_rng(1))
    assert all(np.array_equal(f, frozen[0]) for f in frozen)
    assert any(np.array_equal(frozen[0], f) for f in frames)  # one real frame, held
    lost = degrade(frames, "lost", np.random.default_rng(1))
    assert all(np.array_equal(f, lost[0]) for f in lost) and lost.std() < 5  # flat grey, the sensor's noise
    assert not any(np.array_equal(lost[0], f) for f in frames)


def test_training_faults_stay_the_partial_ones():
    """A recipe's camera-fault augmentation does not change when evaluation conditions are added."""
    from navir_avsr.training.augment import TRAINING_FAULTS

    assert TRAINING_FAULTS == ("blur", "occlusion", "drop", "turn") and set(TRAINING_FAULTS) < set(DEGRADATIONS)
