"""Shared helpers for the navir_avsr training / recognizer tests: a tiny corpus and tiny models."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from navir_avsr.data.corpus import Corpus, CorpusSpec
from navir_avsr.model.decode import Vocab
from navir_avsr.model.features import FeatureConfig
from navir_avsr.model.modelio import save_model_file
from navir_avsr.model.nn.navir import NavirAVSR
from navir_avsr.training.trainer import model_config

#: Small enough that a few CPU training steps take a second or two.
TINY = dict(alpha_image=0.125, alpha_spec=0.125, alpha_video=0.25, video_dim=32, audio_dim=64, head_hidden=(32,))
SPEC = CorpusSpec(name="avsr-test", seed=5, train_speakers=1, unseen_speakers=1)


def tiny_corpus(root: Path) -> Corpus:
    return Corpus(SPEC, cache_dir=root)


def tiny_model_file(path: Path, modality: str = "av", seed: int = 0, quant: str | None = None, grammar=None) -> Path:
    """A random tiny model emitting ``grammar``'s vocabulary (NAVIR by default)."""
    import torch

    from navir_avsr.lang.grammar import NAVIR

    torch.manual_seed(seed)
    m = NavirAVSR(len(Vocab(grammar or NAVIR)), modality, **TINY)
    return save_model_file(path, m, model_config(m, FeatureConfig(), quant, grammar))


def speechlike(seconds: float = 1.5, sr: int = 16000, seed: int = 0) -> np.ndarray:
    """A noisy harmonic tone with an envelope: not speech, but valid non-silent audio."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * sr)) / sr
    env = np.sin(np.pi * t / seconds) ** 2
    return (0.2 * env * np.sin(2 * np.pi * 180 * t) + 0.01 * rng.standard_normal(t.size)).astype(np.float32)


def lips(seconds: float = 1.5, size=(44, 88), seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (int(round(seconds * 25)), *size), dtype=np.uint8)


#: Babble talkers (and the wide voice set) speak with Debian's flite too; without it they are refused.
needs_flite = pytest.mark.skipif(shutil.which("flite") is None,
                                 reason="needs Debian's flite (babble talkers, wide voices)")
#: A noise for tests of plumbing, where which noise does not matter: babble where it can be made.
PLUMBING_NOISE = "babble" if shutil.which("flite") else "pink"


def tiny_train_config(out, **kw):
    """A TrainConfig for a few steps of a TINY model on a handful of clips (``kw`` overrides)."""
    from navir_avsr.training.trainer import TrainConfig

    base = dict(modality="av", noise_train="noisy", out=str(out), epochs=2, batch=2, max_clips=4, val_count=2,
                lr=3e-3, warmup=1, noise_bank=4, save_every=0, log_every=1, threads=1, model_kwargs=TINY)
    base.update(kw)
    return TrainConfig(**base)
