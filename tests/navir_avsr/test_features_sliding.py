"""Causal ``sliding`` normalisation of both streams: what streaming decoding relies on."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from navir_avsr.model.features import (
    FeatureConfig,
    extract,
    log_mel,
    normalise_frames,
    sliding_normalise,
    spec_to_uint8,
    to_uint8,
)
from tests.avsr_helpers import lips
from tests.navir_avsr.test_features_band import SR, _voiced

SLIDING = FeatureConfig(spec_norm="sliding", frame_norm="sliding")


def test_a_prefix_gives_the_same_columns_as_the_whole():
    """Step t depends on steps up to max(t, lead - 1) only: the streaming contract."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, 200)) + np.linspace(0, 4, 200)  # a drifting level: the context matters
    whole = sliding_normalise(x, 60, 20, per_row=True)
    for n in (20, 21, 57, 120, 199):
        np.testing.assert_array_equal(sliding_normalise(x[:, :n], 60, 20, per_row=True), whole[:, :n])
    # ... and a later sample changes nothing before it
    y = x.copy()
    y[:, 150:] += 10
    np.testing.assert_array_equal(sliding_normalise(y, 60, 20, per_row=True)[:, :150], whole[:, :150])
    assert not np.array_equal(sliding_normalise(y, 60, 20, per_row=True)[:, 150:], whole[:, 150:])


def test_the_context_forgets_what_lies_behind_it():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(3, 300))
    y = x.copy()
    y[:, :100] *= 50  # a loud start, more than `context` steps before the end
    a, b = (sliding_normalise(v, 80, 10, per_row=True) for v in (x, y))
    np.testing.assert_array_equal(a[:, 180:], b[:, 180:])
    assert not np.array_equal(a[:, 100:179], b[:, 100:179])


def test_with_the_whole_clip_as_context_it_is_the_clip_normalisation():
    rng = np.random.default_rng(2)
    x = rng.normal(3.0, 2.0, size=(4, 50)).astype(np.float32)
    got = sliding_normalise(x, 50, 50, per_row=False).astype(int)
    assert np.abs(got - to_uint8(x).astype(int)).max() <= 1  # float64 against float32 rounding


def test_per_band_removes_a_fixed_colouring():
    """As the ``band`` normalisation does: a microphone's fixed tilt is a constant per band in dB."""
    audio = _voiced(2.0)
    tilted = lfilter([1.0, -0.6], [1.0], audio).astype(np.float32)
    a, b = (spec_to_uint8(log_mel(v, SR, SLIDING), SLIDING).astype(float) for v in (audio, tilted))
    clip = FeatureConfig()
    c, d = (spec_to_uint8(log_mel(v, SR, clip), clip).astype(float) for v in (audio, tilted))
    assert np.abs(a - b).mean() < 0.5 * np.abs(c - d).mean()


def test_streaming_features_of_a_prefix_match_the_whole_clip():
    """The windows of the first part of a recording, computed before the rest arrives, are those of the whole."""
    audio, frames = _voiced(2.4), lips(2.4)
    whole = extract(audio, SR, frames, SLIDING)
    part = extract(audio[: 40 * SR // 25], SR, frames[:40], SLIDING)
    np.testing.assert_array_equal(part.frames, whole.frames[:40])
    # spectrogram bins whose STFT frame lies inside the prefix (the last ones see the prefix's padding)
    np.testing.assert_array_equal(part.spec[:, :150], whole.spec[:, :150])
    assert SLIDING.streams and not FeatureConfig().streams


def test_frames_sliding_standardises_each_frame_over_its_context():
    frames = lips(1.6).astype(np.float32)
    frames[20:] = frames[20:] * 0.3 + 100  # the light changes half way
    out = normalise_frames(frames.astype(np.uint8), FeatureConfig(frame_norm="sliding", norm_context=10,
                                                                  norm_lead=5))
    late = out[32:].astype(float)  # context entirely after the change
    assert abs(late.mean() - 128) < 12 and late.std() > 10


@pytest.mark.parametrize("bad", [dict(norm_lead=0), dict(norm_lead=80, norm_context=75), dict(frame_norm="x")])
def test_bad_sliding_settings_are_refused(bad):
    with pytest.raises(ValueError):
        FeatureConfig(**bad)
