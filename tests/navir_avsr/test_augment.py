"""navir_avsr.training.augment: noise mixtures, microphones, tempo, camera faults, rooms, and a tiny training run
using them.

The training run (module fixture) uses per-band normalisation and every new
augmentation probability on the tiny corpus of ``avsr_helpers``; QAT from its
float checkpoint must keep the band normalisation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import welch

from navir_avsr.model.features import FeatureConfig, extract
from navir_avsr.training.augment import (
    NoiseBank,
    RoomBank,
    augment_clip,
    camera_fault,
    random_microphone,
    stretch_tempo,
)
from navir_avsr.training.trainer import TrainConfig, Trainer
from tests.avsr_helpers import lips, speechlike, tiny_corpus, tiny_train_config

SR = 16000


def _flatness(x: np.ndarray) -> float:
    _, p = welch(x, SR, nperseg=512)
    p = p[1:]
    return float(np.exp(np.mean(np.log(p))) / np.mean(p))


# --- noise ---------------------------------------------------------------------------------

def test_a_noise_bank_of_two_specs_holds_both_kinds():
    bank = NoiseBank("machinery, white", count=6, seconds=1.0)
    assert bank.bank.shape == (6, SR) and bank.name == "machinery+white"
    flat = [_flatness(r) for r in bank.bank]
    white = [f for i, f in enumerate(flat) if i % 2]
    machinery = [f for i, f in enumerate(flat) if not i % 2]
    assert min(white) > 0.8  # a flat spectrum
    assert max(machinery) < 0.5  # tonal and coloured, nothing like white noise
    one = NoiseBank("white", count=2, seconds=1.0)
    assert one.name == "white" and min(_flatness(r) for r in one.bank) > 0.8
    with pytest.raises(ValueError, match="empty noise spec"):
        NoiseBank(" , ")


# --- microphones ---------------------------------------------------------------------------

def test_random_microphone_keeps_length_and_level_and_changes_the_spectrum():
    x = speechlike(1.0) + (0.02 * np.random.default_rng(1).standard_normal(SR)).astype(np.float32)
    _, p_in = welch(x, SR, nperseg=512)
    for seed in range(5):
        y = random_microphone(x, SR, np.random.default_rng(seed))
        assert y.shape == x.shape and y.dtype == np.float32
        assert np.sqrt(np.mean(y.astype(np.float64) ** 2)) == pytest.approx(np.sqrt(np.mean(x.astype(np.float64) ** 2)),
                                                                          rel=1e-3)
        _, p_out = welch(y, SR, nperseg=512)
        change_db = np.abs(10 * np.log10(p_out[1:] / p_in[1:]))
        assert np.percentile(change_db, 90) > 3.0, seed  # a coloured response, not a gain
    a = random_microphone(x, SR, np.random.default_rng(7))
    np.testing.assert_array_equal(a, random_microphone(x, SR, np.random.default_rng(7)))


# --- tempo ---------------------------------------------------------------------------------

T0 = 1.2  # s: when the click and the flash happen


def _event_clip(seconds: float = 3.0):
    """Quiet noise with a 30 ms click at T0, and dim lips with a three-frame flash at T0."""
    rng = np.random.default_rng(0)
    n = int(seconds * SR)
    audio = (0.3 * np.sin(2 * np.pi * 700 * np.arange(n) / SR) * 0.01 + 0.001 * rng.standard_normal(n))
    i = int(T0 * SR)
    audio[i:i + int(0.03 * SR)] += 0.5 * rng.standard_normal(int(0.03 * SR))
    frames = rng.integers(40, 60, (int(seconds * 25), 44, 88), dtype=np.uint8)
    k = int(T0 * 25)
    frames[k - 1:k + 2] = 250
    return audio.astype(np.float32), frames


def _centre_s(level: np.ndarray, step_s: float) -> float:
    """Mean time of the steps above half-way between the quietest and the loudest (the event's centre)."""
    on = np.flatnonzero(level > 0.5 * (level.min() + level.max()))
    return float((on.mean() + 0.5) * step_s)


def _audio_event_s(f) -> float:
    return _centre_s(f.spec.astype(np.float64).mean(axis=0), f.config.hop / f.config.sample_rate)


def _video_event_s(f) -> float:
    return _centre_s(f.frames.astype(np.float64).mean(axis=(1, 2)), 1.0 / f.config.fps)


@pytest.fixture(scope="module")
def events():
    audio, frames = _event_clip()
    return extract(audio, SR, frames)


@pytest.mark.parametrize("factor", [0.8, 1.0, 1.25])
def test_stretch_tempo_scales_the_windows_and_keeps_the_streams_aligned(events, factor):
    f, cfg = events, events.config
    g = stretch_tempo(f, factor)
    assert abs(g.n_windows - f.n_windows / factor) <= 1
    # Both streams last the same: no more than a frame apart.
    assert abs(g.spec.shape[1] * cfg.hop / cfg.sample_rate - g.frames.shape[0] / cfg.fps) <= 1 / cfg.fps
    assert g.n_windows == math.ceil(g.frames.shape[0] / cfg.video_step) == g.spec_windows.shape[0]
    assert g.frame_index.shape == (g.n_windows, cfg.video_window) and g.centres.shape == (g.n_windows,)
    assert g.frame_index.max() == g.frames.shape[0] - 1
    # The click and the flash move together, each to its time / factor.
    t_a0, t_v0 = _audio_event_s(f), _video_event_s(f)
    assert t_a0 == pytest.approx(T0, abs=0.05) and t_v0 == pytest.approx(T0, abs=0.05)
    t_a, t_v = _audio_event_s(g), _video_event_s(g)
    assert t_a == pytest.approx(t_a0 / factor, abs=0.02)
    assert t_v == pytest.approx(t_v0 / factor, abs=1 / cfg.fps)
    assert abs(t_a - t_v) <= 1 / cfg.fps
    assert g.spec.dtype == np.uint8 and g.frames.dtype == np.uint8


def test_stretch_tempo_keeps_pitch():
    t = np.arange(2 * SR) / SR
    tone = (0.3 * np.sin(2 * np.pi * 700 * t) + 0.3 * np.sin(2 * np.pi * 2500 * t)).astype(np.float32)
    f = extract(tone, SR)
    band = f.spec.astype(np.float64).mean(axis=1)
    peaks = set(np.argsort(band)[-2:])
    for factor in (0.8, 1.25):
        g = stretch_tempo(f, factor)
        assert g.spec.shape[0] == f.spec.shape[0]
        assert set(np.argsort(g.spec.astype(np.float64).mean(axis=1))[-2:]) == peaks


def test_stretch_tempo_works_on_one_stream_and_refuses_bad_factors():
    a = extract(speechlike(2.0), SR)
    v = extract(None, SR, lips(2.0))
    ga, gv = stretch_tempo(a, 1.25), stretch_tempo(v, 1.25)
    assert ga.frames is None and abs(ga.n_windows - a.n_windows / 1.25) <= 1
    assert gv.spec is None and gv.frames.shape[0] == round(v.frames.shape[0] / 1.25)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="positive"):
            stretch_tempo(a, bad)


# --- camera --------------------------------------------------------------------------------

def test_camera_fault_keeps_shape_and_mostly_changes_the_frames():
    frames = lips(1.2)
    changed = 0
    for seed in range(16):
        out = camera_fault(frames, np.random.default_rng(seed))
        assert out.shape == frames.shape and out.dtype == np.uint8
        if np.all(out == out[:1]):  # the frozen fault: every frame one of the input's
            assert any(np.array_equal(out[0], f) for f in frames)
        changed += not np.array_equal(out, frames)
    assert changed >= 14


# --- rooms ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def rooms():
    return RoomBank(1, seed=0)


def test_room_bank_is_deterministic_for_a_seed(rooms):
    again, other = RoomBank(1, seed=0), RoomBank(1, seed=1)
    np.testing.assert_array_equal(rooms.rirs[0], again.rirs[0])
    assert not (rooms.rirs[0].shape == other.rirs[0].shape and np.array_equal(rooms.rirs[0], other.rirs[0]))
    assert np.all(np.isfinite(rooms.rirs[0])) and rooms.rirs[0].size > 0.1 * SR


def test_augment_clip_with_a_room_reverberates_and_keeps_the_length(rooms, tmp_path):
    cfg = TrainConfig(noise_train="clean", room_p=1.0, flip_p=0.0, jitter_p=0.0, out=str(tmp_path))
    audio, frames = speechlike(1.0), lips(1.0)
    a, f, snr = augment_clip(audio, frames, cfg, np.random.default_rng(0), None, rooms)
    assert snr is None and a.shape == audio.shape and a.dtype == np.float32
    assert not np.allclose(a, audio, atol=1e-3)
    np.testing.assert_array_equal(f, frames)  # the lips are not the room's business
    # The tail rings on after the tone has faded.
    assert np.mean(a[-800:] ** 2) > 2 * np.mean(audio[-800:] ** 2)


def test_augment_clip_microphone_and_camera_fault_touch_only_their_stream(tmp_path):
    audio, frames = speechlike(1.0), lips(1.0)
    mic = TrainConfig(noise_train="clean", mic_p=1.0, flip_p=0.0, jitter_p=0.0, out=str(tmp_path))
    a, f, _ = augment_clip(audio, frames, mic, np.random.default_rng(0), None)
    assert a.shape == audio.shape and not np.allclose(a, audio) and np.array_equal(f, frames)
    cam = TrainConfig(noise_train="clean", video_fault_p=1.0, flip_p=0.0, jitter_p=0.0, out=str(tmp_path))
    a, f, _ = augment_clip(audio, frames, cam, np.random.default_rng(0), None)
    assert np.array_equal(a, audio) and f.shape == frames.shape and not np.array_equal(f, frames)


@pytest.mark.parametrize("name", ["room_p", "mic_p", "tempo_p", "video_fault_p"])
def test_train_config_refuses_probabilities_outside_0_1(name):
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="probability"):
            TrainConfig(**{name: bad})
    TrainConfig(**{name: 0.0})
    TrainConfig(**{name: 1.0})


# --- a tiny training run -------------------------------------------------------------------

def _cfg(out, **kw):
    """A tiny run with every augmentation of augment.py switched on."""
    base = dict(epochs=1, noise_bank=2, noise="machinery,white", spec_norm="band", room_p=0.5, room_bank=1,
                mic_p=0.5, tempo_p=0.5, video_fault_p=0.5, spec_p=0.5)
    base.update(kw)
    return tiny_train_config(out, **base)


@pytest.fixture(scope="module")
def band_run(tmp_path_factory):
    import torch

    root = tmp_path_factory.mktemp("augment-train")
    corpus = tiny_corpus(root / "cache")
    torch.manual_seed(0)
    trainer = Trainer(_cfg(root / "float"), corpus=corpus, progress=False)
    losses = list(trainer.steps())
    return root, corpus, trainer, losses


def test_a_band_norm_run_with_every_augmentation_trains(band_run):
    from navir_avsr.model.modelio import load_model_file

    root, _, trainer, losses = band_run
    assert len(losses) == trainer.total_steps > 0 and all(np.isfinite(losses))
    assert trainer.fcfg.spec_norm == "band"
    assert trainer.rooms is not None and trainer.bank.name == "machinery+white"
    blob = load_model_file(root / "float" / "last.pt")
    assert blob["config"]["features"]["spec_norm"] == "band" and not blob["config"]["quant"]


def test_qat_from_a_band_checkpoint_keeps_band_norm(band_run, tmp_path):
    from navir_avsr.model.modelio import load_model_file
    from navir_avsr.model.recognizer import Recognizer

    root, corpus, _, _ = band_run
    # The QAT run's own spec_norm is the default: the checkpoint's must win.
    cfg = _cfg(tmp_path / "qat", qat=True, init=str(root / "float" / "last.pt"), spec_norm="clip", max_clips=2,
               val_count=1)
    t = Trainer(cfg, corpus=corpus, progress=False)
    assert t.fcfg.spec_norm == "band"
    assert all(np.isfinite(list(t.steps())))
    blob = load_model_file(tmp_path / "qat" / "last.pt")
    assert blob["config"]["features"]["spec_norm"] == "band" and blob["config"]["quant"]
    assert FeatureConfig(**blob["config"]["features"]) == FeatureConfig(spec_norm="band")
    assert Recognizer.load(tmp_path / "qat" / "last.pt").features.spec_norm == "band"


def test_a_sliding_norm_run_trains_and_its_model_streams(tmp_path):
    """Both streams normalised causally: the file records it and the recognizer reads it back."""
    import torch

    from navir_avsr.model.recognizer import Recognizer

    corpus = tiny_corpus(tmp_path / "cache")
    torch.manual_seed(0)
    t = Trainer(_cfg(tmp_path / "run", spec_norm="sliding", frame_norm="sliding", max_clips=2, val_count=1),
                corpus=corpus, progress=False)
    assert t.fcfg.streams
    assert all(np.isfinite(list(t.steps())))
    rec = Recognizer.load(tmp_path / "run" / "last.pt")
    assert rec.features == FeatureConfig(spec_norm="sliding", frame_norm="sliding") and rec.features.streams
