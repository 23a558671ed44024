"""Lip frames: they carry the words, follow the audio envelope, close on bilabials; and speak() clips."""

import numpy as np
import pytest

from navir_avsr.lang.grammar import GRID, GrammarError
from navir_avsr.media.spec import MAX_CLIP_SECONDS
from navir_avsr.speech import NOISE_FLOOR_DB, speak, speak_with_timeline, speaker_pool
from navir_avsr.speech.lips import render_lips
from navir_avsr.speech.tts import Phoneme
from navir_avsr.speech.visemes import OPEN, frame_times, mouth_opening, trajectory

SPEAKERS = speaker_pool("train", 3, seed=11) + speaker_pool("unseen", 2, seed=11)
SENTS = ("move the blue cube into the box", "spin the battery clockwise", "pick up the white ball")


def envelope(clip):
    hop = int(round(clip.sample_rate / clip.fps))
    n = len(clip.frames)
    a = np.pad(clip.audio, (0, max(0, n * hop - clip.audio.size)))[: n * hop].reshape(n, hop)
    return np.sqrt((a.astype(np.float64) ** 2).mean(1))


def best_r(x, y, lags=range(-2, 3)):
    out = []
    for lag in lags:
        a, b = (x[lag:], y[: len(y) - lag]) if lag >= 0 else (x[:lag], y[-lag:])
        out.append(np.corrcoef(a, b)[0, 1])
    return max(out)


@pytest.fixture(scope="module")
def clips():
    return {(s.id, t): speak_with_timeline(t, s, seed=1) + (s,) for s in SPEAKERS for t in SENTS}


def test_clip_shape_and_padding(clips):
    for (sid, text), (clip, phonemes, s) in clips.items():
        assert clip.sample_rate == 16000 and clip.fps == 25.0 and clip.speaker == sid
        assert clip.frames.shape == (int(np.ceil(clip.duration * 25 - 1e-9)), 44, 88)
        assert clip.noise is None and clip.snr_db is None
        assert clip.duration <= MAX_CLIP_SECONDS
        assert [w.word for w in clip.words] == text.split()
        assert 0.09 <= clip.words[0].start and clip.words[-1].end <= clip.duration - 0.09
        for a, b in zip(clip.words, clip.words[1:]):
            assert a.start <= a.end <= b.start


def test_noise_floor_about_40_db_down(clips):
    clip, _, _ = clips[(SPEAKERS[0].id, SENTS[0])]
    sr = clip.sample_rate
    lead = clip.audio[: int(clip.words[0].start * sr) - 800]
    speech = clip.audio[int(clip.words[0].start * sr): int(clip.words[-1].end * sr)]
    assert np.all(lead != 0)  # never exact digital silence
    level = 10 * np.log10(np.mean(lead.astype(np.float64) ** 2) / np.mean(speech.astype(np.float64) ** 2))
    assert NOISE_FLOOR_DB - 3 < level < NOISE_FLOOR_DB + 3


def test_deterministic():
    s = SPEAKERS[1]
    a, b = speak(SENTS[1], s, seed=7), speak(SENTS[1], s, seed=7)
    assert np.array_equal(a.audio, b.audio) and np.array_equal(a.frames, b.frames) and a.words == b.words
    c = speak(SENTS[1], s, seed=8)
    assert not np.array_equal(a.frames[: len(c.frames)], c.frames[: len(a.frames)])


def test_grammar_checked_and_grid_accepted():
    with pytest.raises(GrammarError, match="frobnicate"):
        speak("frobnicate the box", SPEAKERS[0])
    clip = speak("set blue at a one now", SPEAKERS[0], grammar=GRID)
    assert [w.word for w in clip.words] == ["set", "blue", "at", "a", "one", "now"]


# Thresholds, from 90 clips (30 speakers of both splits, 3 sentences each):
# Pearson r of the per-frame mouth opening against the per-frame RMS envelope,
# best lag within +-2 frames: min 0.19, 5th percentile 0.34, mean 0.58; of the
# mean absolute pixel change from the first (resting) frame: min 0.28, 5th pct
# 0.37, mean 0.57.  Control, the opening against another clip's envelope:
# mean 0.27 (speech-vs-silence structure is shared by all clips).  So: every
# clip above 0.15, the mean above 0.45, and 0.15 above the mismatched control.
def test_mouth_opening_follows_audio_envelope(clips):
    r_model, r_pixels, r_control = [], [], []
    items = list(clips.values())
    for k, (clip, phonemes, s) in enumerate(items):
        env = envelope(clip)
        opening = mouth_opening(phonemes, len(clip.frames), s.face, clip.fps)
        f = clip.frames.astype(np.float32)
        motion = np.abs(f - f[0]).mean((1, 2))
        r_model.append(best_r(opening, env))
        r_pixels.append(best_r(motion, env))
        other = envelope(items[(k + 4) % len(items)][0])
        n = min(len(other), len(opening))
        r_control.append(best_r(opening[:n], other[:n]))
    assert min(r_model) > 0.15 and np.mean(r_model) > 0.45, r_model
    assert min(r_pixels) > 0.15 and np.mean(r_pixels) > 0.45, r_pixels
    assert np.mean(r_model) > np.mean(r_control) + 0.15, (r_model, r_control)


def test_bilabial_closures_close(clips):
    for clip, phonemes, s in clips.values():
        opening = mouth_opening(phonemes, len(clip.frames), s.face, clip.fps)
        t = frame_times(len(clip.frames), clip.fps)
        peak = np.percentile(opening, 95)
        for p in phonemes:
            if p.symbol.lstrip("',") in ("p", "b", "m"):
                # the lips lead the sound by face.lead
                near = (t >= p.start - s.face.lead - 0.02) & (t <= p.end - s.face.lead + 0.02)
                assert near.any() and opening[near].min() < 0.2 * peak, (p, opening[near], peak)


def test_visemes_have_their_shape():
    from navir_avsr.speech.speakers import Face

    face = Face(lead=0.0)
    def at(sym):
        return trajectory([Phoneme(sym, 0.0, 0.4)], np.array([0.2]), face)[0]
    a, u, i, m, f = at("'a"), at("'u:"), at("'i:"), at("m"), at("f")
    assert a[OPEN] > 0.8 and m[OPEN] < 0.05  # open vowel drops the jaw, bilabial closes
    assert u[1] > 0.8 and u[1] > a[1] + 0.5  # rounded vowel puckers
    assert i[2] > 0.6  # close front vowel spreads
    assert f[3] > 0.8  # labiodental tucks the lower lip


def test_transitions_are_smooth():
    # An open vowel between two bilabials: no jump larger than a fraction of the range per frame.
    ph = [Phoneme("_", 0.0, 0.2), Phoneme("m", 0.2, 0.3), Phoneme("'a", 0.3, 0.5), Phoneme("b", 0.5, 0.58),
          Phoneme("_", 0.58, 0.9)]
    from navir_avsr.speech.speakers import Face

    o = trajectory(ph, np.arange(0, 0.9, 0.005), Face())[:, OPEN]
    assert o.max() > 0.6
    assert np.abs(np.diff(o)).max() < 0.1  # per 5 ms


def test_two_speakers_look_different(clips):
    # Mean |difference| per pixel, same sentence and seed, frame by frame.
    # Measured over 28 pairs of 8 speakers: min 16, median 59 grey levels;
    # one speaker with another seed (head sway, camera noise): median 7.
    diffs = []
    for i, s in enumerate(SPEAKERS):
        for t in SPEAKERS[i + 1:]:
            a, b = clips[(s.id, SENTS[0])][0], clips[(t.id, SENTS[0])][0]
            n = min(len(a.frames), len(b.frames))
            diffs.append(np.abs(a.frames[:n].astype(float) - b.frames[:n].astype(float)).mean())
    assert min(diffs) > 10.0, diffs


def test_two_sentences_look_different():
    # Same speaker, same seed: only the words differ.  Compare the lip motion
    # (frame minus the resting first frame), which carries the words.
    s = SPEAKERS[0]
    a, b = speak(SENTS[0], s, seed=3), speak(SENTS[1], s, seed=3)
    n = min(len(a.frames), len(b.frames))
    ma = np.abs(a.frames[:n].astype(float) - a.frames[0]).mean((1, 2))
    mb = np.abs(b.frames[:n].astype(float) - b.frames[0]).mean((1, 2))
    assert np.corrcoef(ma, mb)[0, 1] < 0.7
    assert np.abs(a.frames[:n].astype(float) - b.frames[:n].astype(float)).mean() > 2.0


def test_render_sizes_and_empty():
    from navir_avsr.speech.speakers import Face

    rng = np.random.default_rng(0)
    ph = [Phoneme("'a", 0.1, 0.3)]
    assert render_lips(ph, 5, Face(), rng, size=(32, 64)).shape == (5, 32, 64)
    assert render_lips(ph, 0, Face(), rng).shape == (0, 44, 88)
