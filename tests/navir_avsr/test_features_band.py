"""Per-band log-mel normalisation (``FeatureConfig(spec_norm="band")``), ``assemble``, and the config in model files."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from navir_avsr.model.features import (
    SPEC_NORMS,
    FeatureConfig,
    FeatureError,
    assemble,
    extract,
    log_mel,
    normalise_frames,
    spec_to_uint8,
)
from tests.avsr_helpers import TINY, lips

SR = 16000
BAND = FeatureConfig(spec_norm="band")


def _voiced(seconds: float = 1.6, seed: int = 0) -> np.ndarray:
    """A buzz with a gliding F0 and a moving envelope: broadband and not stationary, like speech."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SR)) / SR
    f0 = 120 + 40 * np.sin(2 * np.pi * 0.7 * t)
    src = 0.3 * np.sign(np.sin(2 * np.pi * np.cumsum(f0) / SR)) + 0.05 * rng.standard_normal(t.size)
    env = (0.2 + np.sin(np.pi * t / seconds) ** 2) * (0.6 + 0.4 * np.sin(2 * np.pi * 3 * t))
    return (src * env).astype(np.float32)


def _uint8_spec(audio: np.ndarray, cfg: FeatureConfig) -> np.ndarray:
    return spec_to_uint8(log_mel(audio, SR, cfg), cfg).astype(np.float64)


@pytest.mark.parametrize("b,a", [([1.0, -0.6], [1.0]), ([1.0], [1.0, -0.5])], ids=["tilt-up", "tilt-down"])
def test_band_norm_cancels_a_static_eq_that_clip_norm_keeps(b, a):
    x = _voiced()
    y = lfilter(b, a, x).astype(np.float32)  # the same clip through a fixed microphone response
    band = np.abs(_uint8_spec(x, BAND) - _uint8_spec(y, BAND)).mean()
    clip = np.abs(_uint8_spec(x, FeatureConfig()) - _uint8_spec(y, FeatureConfig())).mean()
    assert band < 1.0  # grey levels out of 255: nearly the same input
    assert clip > 4.0 and clip > 10 * band


def test_band_norm_removes_a_per_band_offset_exactly_and_keeps_the_clip_scale():
    spec = log_mel(_voiced(), SR, BAND)
    offset = np.linspace(-12.0, 9.0, spec.shape[0], dtype=np.float32)[:, None]
    a, b = spec_to_uint8(spec, BAND), spec_to_uint8(spec + offset, BAND)
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 1
    assert a.dtype == np.uint8 and a.shape == spec.shape
    # Each band's mean is gone before the clip-wide standardisation: band means sit near 128.
    assert np.abs(a.astype(np.float64).mean(axis=1) - 128).max() < 3
    # Clip norm keeps the offset as a level difference between bands.
    c = spec_to_uint8(spec + offset, FeatureConfig()).astype(np.float64)
    assert np.ptp(c.mean(axis=1)) > 20


def test_unknown_spec_norm_is_refused():
    assert SPEC_NORMS == ("clip", "band", "sliding")
    with pytest.raises(ValueError, match="spec_norm"):
        FeatureConfig(spec_norm="cmvn")
    assert FeatureConfig().spec_norm == "clip"


@pytest.mark.parametrize("cfg", [FeatureConfig(), BAND], ids=["clip", "band"])
def test_assemble_equals_extract_for_the_same_streams(cfg):
    audio, frames = _voiced(1.5), lips(1.5)
    spec, vid = spec_to_uint8(log_mel(audio, SR, cfg), cfg), normalise_frames(frames, cfg)
    for args, streams in (((audio, SR, frames), (spec, vid)), ((audio, SR, None), (spec, None)),
                          ((None, SR, frames), (None, vid))):
        e, a = extract(*args, cfg=cfg), assemble(*streams, cfg)
        assert e.n_windows == a.n_windows and a.config == cfg
        for name in ("frames", "spec", "frame_index", "spec_windows", "centres"):
            x, y = getattr(e, name), getattr(a, name)
            assert (x is None) == (y is None), name
            if x is not None:
                np.testing.assert_array_equal(x, y, err_msg=name)


def test_assemble_refuses_nothing_and_streams_of_different_lengths():
    with pytest.raises(FeatureError):
        assemble(None, None)
    spec = spec_to_uint8(log_mel(_voiced(3.0), SR))
    with pytest.raises(FeatureError, match="must cover the same clip"):
        assemble(spec, normalise_frames(lips(1.0)))


def test_extract_with_band_norm_differs_from_clip_norm():
    audio = lfilter([1.0, -0.6], [1.0], _voiced()).astype(np.float32)
    assert not np.array_equal(extract(audio, SR, cfg=BAND).spec, extract(audio, SR).spec)


def _model_file(path, fcfg: FeatureConfig, drop: tuple[str, ...] = ()):
    import torch

    from navir_avsr.model.decode import Vocab
    from navir_avsr.model.modelio import save_model_file
    from navir_avsr.model.nn.navir import NavirAVSR
    from navir_avsr.training.trainer import model_config

    torch.manual_seed(0)
    m = NavirAVSR(len(Vocab()), "audio", **TINY)
    config = model_config(m, fcfg, None)
    for k in drop:
        del config["features"][k]
    return save_model_file(path, m, config)


def test_a_model_file_keeps_its_feature_config(tmp_path):
    from navir_avsr.model.modelio import load_model_file
    from navir_avsr.model.recognizer import Recognizer

    cfg = FeatureConfig(spec_norm="band", frame_size=(32, 64))
    path = _model_file(tmp_path / "band.pt", cfg)
    rec = Recognizer.load(path)
    assert rec.features == cfg and rec.features.spec_norm == "band"
    # The trainer's way (QAT and resume rebuild the config from the file's JSON).
    fc = load_model_file(path)["config"]["features"]
    assert isinstance(fc["frame_size"], list)
    assert FeatureConfig(**fc) == cfg
    # What the recognizer computes is the band-normalised spectrogram.
    audio = lfilter([1.0, -0.6], [1.0], _voiced()).astype(np.float32)
    np.testing.assert_array_equal(rec.features_of(audio, SR).spec, extract(audio, SR, cfg=cfg).spec)


def test_a_model_file_from_before_spec_norm_loads_with_clip_norm(tmp_path):
    from navir_avsr.model.recognizer import Recognizer

    path = _model_file(tmp_path / "old.pt", FeatureConfig(), drop=("spec_norm",))
    assert Recognizer.load(path).features == FeatureConfig()
