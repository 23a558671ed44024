"""The integer path's arithmetic is exact: float kernels over integers equal int64 arithmetic, on any CPU."""

from __future__ import annotations

import numpy as np
import pytest

from navir_avsr.model.nn.integer import accumulate, activate
from navir_avsr.model.nn.quant import IntLayer


def _same_pad(x: np.ndarray, k: int, s: int) -> np.ndarray:
    pads = []
    for n in x.shape[2:]:
        total = max((-(-n // s) - 1) * s + k - n, 0)
        pads.append((total // 2, total - total // 2))
    return np.pad(x, [(0, 0), (0, 0)] + pads)


def _conv_int64(x: np.ndarray, w: np.ndarray, k: int, s: int, groups: int = 1) -> np.ndarray:
    """A plain int64 'same' cross-correlation, the reference."""
    xp = _same_pad(x.astype(np.int64), k, s)
    n, c, h, wd = xp.shape
    ho, wo = (h - k) // s + 1, (wd - k) // s + 1
    o = w.shape[0]
    out = np.zeros((n, o, ho, wo), np.int64)
    per = c // groups
    for oc in range(o):
        g = oc // (o // groups)
        for i in range(k):
            for j in range(k):
                patch = xp[:, g * per:(g + 1) * per, i:i + s * ho:s, j:j + s * wo:s]
                out[:, oc] += np.einsum("nchw,c->nhw", patch, w[oc, :, i, j].astype(np.int64))
    return out


@pytest.mark.parametrize("stride", [1, 2])
@pytest.mark.parametrize("xmax", [15, 255])
def test_convolutions_equal_int64_arithmetic(stride, xmax):
    rng = np.random.default_rng(stride * 1000 + xmax)
    x = rng.integers(0, xmax + 1, (3, 6, 9, 7)).astype(np.int16)
    w = rng.integers(-127 if xmax == 255 else -7, 8 if xmax == 15 else 128, (5, 6, 3, 3)).astype(np.int8)
    acc, _ = accumulate(IntLayer("c", "conv", (w,), stride=stride, kernel=3), x)
    np.testing.assert_array_equal(acc, _conv_int64(x, w, 3, stride))
    dw = rng.integers(-7, 8, (6, 1, 3, 3)).astype(np.int8)
    pw = rng.integers(-7, 8, (4, 6, 1, 1)).astype(np.int8)
    acc, _ = accumulate(IntLayer("s", "separable", (dw, pw), stride=stride, kernel=3), x)
    np.testing.assert_array_equal(acc, _conv_int64(_conv_int64(x, dw, 3, stride, groups=6), pw, 1, 1))


def test_a_bound_past_float32_runs_in_float64_exactly():
    """Accumulators past 2**24 would round in float32: such a layer must still come out exact."""
    rng = np.random.default_rng(0)
    x = rng.integers(30000, 32767, (1, 64, 5, 5)).astype(np.int64)
    w = rng.integers(100, 127, (3, 64, 3, 3)).astype(np.int8)
    acc, _ = accumulate(IntLayer("big", "conv", (w,), kernel=3), x)
    ref = _conv_int64(x, w, 3, 1)
    assert ref.max() > 2**24
    np.testing.assert_array_equal(acc, ref)


def test_activation_in_float64_equals_the_int64_form():
    rng = np.random.default_rng(1)
    steps = np.concatenate([rng.integers(1, 40, 20), rng.integers(1, 2**36, 20)]).astype(np.int64)
    thresholds = rng.integers(-2**30, 2**30, steps.size).astype(np.int64)
    acc = thresholds[None, :] + rng.integers(-3, 3, (4000, 1)) * steps[None, :] // 16  # near every step edge
    acc = acc + rng.integers(-2, 3, acc.shape)
    acc = np.concatenate([acc, rng.integers(-2**31, 2**31, (4000, steps.size))]).astype(np.float64)
    for bits in (1, 4, 8):
        np.testing.assert_array_equal(activate(acc, thresholds, steps, bits),
                                      activate(acc, thresholds, steps, bits, exact_int=True))
