"""Features: log-mel, frame normalisation, aligned windowing, bad input."""

import math

import numpy as np
import pytest

from navir_avsr.lang.grammar import NAVIR
from navir_avsr.model.features import (
    ClipFeatures,
    FeatureConfig,
    FeatureError,
    extract,
    log_mel,
    mel_filterbank,
    normalise_frames,
    window_layout,
)

CFG = FeatureConfig()


def _noise(seconds, sr=16000, seed=0, level=0.05):
    return (level * np.random.default_rng(seed).standard_normal(int(seconds * sr))).astype(np.float32)


def test_filterbank_matches_librosa():
    librosa = pytest.importorskip("librosa")
    ours = mel_filterbank(16000, 512, 112, 0.0, 8000.0)
    ref = librosa.filters.mel(sr=16000, n_fft=512, n_mels=112, fmin=0.0, fmax=8000.0)
    assert ours.shape == (112, 257)
    np.testing.assert_allclose(ours, ref, rtol=1e-4, atol=1e-7)
    assert (ours.max(axis=1) > 0).all(), "no empty mel band"


def test_log_mel_shape_and_tone():
    spec = log_mel(_noise(3.0))
    assert spec.shape == (112, 300) and spec.dtype == np.float32
    t = np.arange(48000) / 16000
    tone = (0.3 * np.sin(2 * np.pi * 1000 * t)).astype(np.float32)
    band = log_mel(tone).mean(axis=1).argmax()
    fb = mel_filterbank(16000, 512, 112, 0.0, 8000.0)
    assert abs(int(band) - int(fb[:, round(1000 / 31.25)].argmax())) <= 1


def test_bins_align_with_frames():
    # A click at 1.0 s lands in bin 100 (bin j covers [j, j+1) * 10 ms), frame 25 of the video.
    a = _noise(2.0, level=1e-3)
    a[16000 + 80] = 1.0
    spec = log_mel(a)
    assert abs(int(spec.max(axis=0).argmax()) - 100) <= 1


def test_windows_centre_audio_on_video():
    for n in (1, 7, 50, 75, 100):
        idx, start, centres = window_layout(n, CFG)
        assert idx.shape == (math.ceil(n / CFG.video_step), CFG.video_window)
        # Unclamped video window centre, in frames, vs audio window centre, in bins.
        vstart = np.arange(len(start)) * CFG.video_step - (CFG.video_window - CFG.video_step) // 2
        v_centre_s = (vstart + CFG.video_window / 2) / CFG.fps
        a_centre_s = (start + CFG.audio_window / 2) * CFG.hop / CFG.sample_rate
        np.testing.assert_allclose(v_centre_s, a_centre_s, atol=1e-12)
        np.testing.assert_allclose(centres, v_centre_s)
        assert idx.min() >= 0 and idx.max() <= n - 1


def test_click_and_flash_share_a_window():
    """An event at time t sits at the centre of both streams of the window centred on t."""
    a = _noise(3.0, level=1e-3)
    frames = np.full((75, 44, 88), 50, np.uint8)
    k = 10
    f = extract(a, 16000, frames)
    t = f.centres[k]
    a[int(round(t * 16000))] = 1.0
    frames[int(t * 25)] = 250  # the frame starting at t
    f = extract(a, 16000, frames)
    win_audio = f.spec_windows[k].astype(int).max(axis=0)
    assert abs(int(win_audio.argmax()) - CFG.audio_window // 2) <= 1
    win_frames = f.frames[f.frame_index[k]].reshape(CFG.video_window, -1).mean(axis=1)
    assert int(win_frames.argmax()) == CFG.video_window // 2


def test_windows_leave_room_for_ctc():
    longest = NAVIR.max_words
    n_frames = int(2.0 * CFG.fps)  # the shortest renderings of the 7-word sentences
    n_windows = window_layout(n_frames, CFG)[0].shape[0]
    assert n_windows >= 2 * longest + 1, (n_windows, longest)


def test_extract_shapes_and_types():
    f = extract(_noise(3.0), 16000, np.random.default_rng(1).integers(0, 256, (75, 44, 88), dtype=np.uint8))
    assert isinstance(f, ClipFeatures)
    assert f.n_windows == 25
    assert f.frames.shape == (75,) + CFG.frame_size and f.frames.dtype == np.uint8
    assert f.spec.shape == (112, 300) and f.spec.dtype == np.uint8
    assert f.spec_windows.shape == (25, 112, CFG.audio_window) and f.spec_windows.dtype == np.uint8
    audio_only = extract(_noise(3.0), 16000)
    assert audio_only.frames is None and audio_only.n_windows == 25
    video_only = extract(frames=np.zeros((50, 44, 88), np.uint8))
    assert video_only.spec_windows is None and video_only.n_windows == 17


def test_frames_normalised_and_resized():
    rng = np.random.default_rng(2)
    dark = rng.integers(0, 40, (20, 60, 100), dtype=np.uint8)  # wrong size, low contrast
    out = normalise_frames(dark)
    assert out.shape == (20,) + CFG.frame_size and out.dtype == np.uint8
    assert abs(float(out.mean()) - 128) < 2 and 20 < float(out.std()) < 40
    colour = rng.integers(0, 256, (5, 44, 88, 3), dtype=np.uint8)
    assert normalise_frames(colour).shape == (5,) + CFG.frame_size
    small = rng.integers(0, 256, (3, 20, 30), dtype=np.uint8)  # upscaled, frame by frame
    assert normalise_frames(small).shape == (3,) + CFG.frame_size


def test_stacked_resize_equals_per_frame():
    import cv2

    from navir_avsr.model.features import to_uint8
    f = np.random.default_rng(3).integers(0, 256, (9, 44, 88), dtype=np.uint8)
    h, w = CFG.frame_size
    ref = np.stack([cv2.resize(x.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) for x in f])
    np.testing.assert_array_equal(normalise_frames(f), to_uint8(ref))


def test_wrong_sample_rate_is_resampled():
    a8 = _noise(3.0, sr=8000)
    assert log_mel(a8, 8000).shape == (112, 300)


@pytest.mark.parametrize("bad, match", [
    (np.zeros(0, np.float32), "empty"),
    (np.zeros(16000, np.float32), "silent"),
    (np.array([0.1, np.nan] * 8000, np.float32), "NaN"),
    (np.ones((3, 3, 3), np.float32), "1-D"),
])
def test_bad_audio(bad, match):
    with pytest.raises(ValueError, match=match):
        extract(bad, 16000)
    assert issubclass(FeatureError, ValueError)


def test_bad_frames():
    with pytest.raises(ValueError, match="NaN"):
        normalise_frames(np.full((4, 44, 88), np.nan, np.float32))
    with pytest.raises(ValueError, match="shape"):
        normalise_frames(np.zeros((44, 88), np.uint8))
    with pytest.raises(ValueError, match="no usable"):
        normalise_frames(np.zeros((0, 44, 88), np.uint8))
    with pytest.raises(ValueError, match="give audio"):
        extract()


def test_streams_of_different_length_are_refused():
    with pytest.raises(ValueError, match="same clip"):
        extract(_noise(1.0), 16000, np.zeros((75, 44, 88), np.uint8))
    extract(_noise(3.02), 16000, np.zeros((75, 44, 88), np.uint8))  # a frame's worth is fine
