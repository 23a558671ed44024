"""Lossy codecs in memory: the waveform comes back the same length, on time, and changed."""

from __future__ import annotations

import numpy as np
import pytest

from navir_avsr.media.codec import CODECS, CodecError, round_trip

SR = 16000


def _tone_with_click(seconds=1.5):
    t = np.arange(int(seconds * SR)) / SR
    rng = np.random.default_rng(0)
    x = (0.3 * np.sin(2 * np.pi * 220 * t) * np.sin(np.pi * t / seconds) ** 2
         + 0.02 * rng.standard_normal(t.size)).astype(np.float32)
    x[8000:8160] += 0.8  # a click at 0.5 s: where it comes back says whether the codec's delay was removed
    return x


@pytest.mark.parametrize("codec", sorted(CODECS))
def test_a_codec_keeps_length_and_timing(codec):
    x = _tone_with_click()
    lo, hi = CODECS[codec][3]
    y = round_trip(x, SR, codec, lo)
    assert y.shape == x.shape and y.dtype == np.float32
    lag = int(np.argmax(np.correlate(y[7000:10000], x[7900:8400], "valid"))) - 900
    assert abs(lag) <= 2  # aligned to the lips and word timings
    err = np.sqrt(np.mean((y - x) ** 2) / np.mean(x ** 2))
    assert 0.01 < err < 0.6  # changed, as a lossy channel changes it, but still the same sound


def test_bad_codecs_and_bit_rates_are_refused():
    x = _tone_with_click(0.5)
    with pytest.raises(CodecError, match="unknown codec"):
        round_trip(x, SR, "vorbis", 32000)
    with pytest.raises(CodecError, match="expected"):
        round_trip(x, SR, "opus", 500000)


def test_the_codec_channel_augmentation_is_seeded():
    from navir_avsr.training.augment import codec_channel

    x = _tone_with_click(1.0)
    a = codec_channel(x, np.random.default_rng(3))
    b = codec_channel(x, np.random.default_rng(3))
    assert a.shape == x.shape and np.array_equal(a, b)
