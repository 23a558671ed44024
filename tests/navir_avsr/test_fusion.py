"""The fusion head: fused, audio-only and video-only heads and a gate, on the chip's dense layers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navir_avsr.lang.grammar import NAVIR
from navir_avsr.model.decode import Vocab
from navir_avsr.model.nn import NavirAVSR
from navir_avsr.model.nn.navir import FUSION_HEADS, FusionHead, fuse, stream_weights
from tests.avsr_helpers import TINY, lips, speechlike, tiny_corpus, tiny_train_config

V = len(Vocab(NAVIR))
FUSED = {**TINY, "fusion": True}


def test_each_single_stream_head_reads_only_its_stream_even_after_training():
    torch.manual_seed(0)
    head = FusionHead(video_dim=8, audio_dim=12, vocab_size=5, hidden=6, gate_hidden=4)
    opt = torch.optim.AdamW(head.parameters(), lr=1e-2, weight_decay=1e-2)
    for _ in range(5):
        opt.zero_grad()
        head(torch.randn(7, 20)).pow(2).mean().backward()
        opt.step()
    x = torch.randn(3, 20)
    moved_video, moved_audio = x.clone(), x.clone()
    moved_video[:, :8] += 5
    moved_audio[:, 8:] += 5
    with torch.no_grad():
        y, yv, ya = head(x), head(moved_video), head(moved_audio)
    a, v = slice(5, 10), slice(10, 15)
    torch.testing.assert_close(y[:, a], yv[:, a])  # the audio head does not see the video embedding
    torch.testing.assert_close(y[:, v], ya[:, v])  # nor the video head the audio one
    # the fused head and the gate see both
    assert not torch.allclose(y[:, :5], yv[:, :5]) and not torch.allclose(y[:, 15:], ya[:, 15:])


def test_fuse_is_the_gate_weighted_mixture_of_the_heads():
    rng = np.random.default_rng(0)
    out = rng.normal(size=(4, 3 * 5 + 3))
    logp = fuse(out, 5)
    np.testing.assert_allclose(np.exp(logp).sum(axis=1), 1.0)
    heads = [np.exp(fuse(out, 5, h)) for h in FUSION_HEADS]
    w = stream_weights(out, 5)
    np.testing.assert_allclose(np.exp(logp), sum(w[:, [i]] * heads[i] for i in range(3)))
    gate_on_audio = out.copy()
    gate_on_audio[:, 15:] = [-50, 50, -50]
    np.testing.assert_allclose(fuse(gate_on_audio, 5), fuse(out, 5, "audio"), atol=1e-12)
    with pytest.raises(ValueError):
        fuse(out, 6)
    with pytest.raises(ValueError):
        fuse(out, 5, "lips")


def test_a_fusion_model_is_av_only():
    with pytest.raises(ValueError):
        NavirAVSR(V, "audio", fusion=True)
    m = NavirAVSR(V, "av", **FUSED)
    assert m.fused and m.config["fusion"] is True
    assert "fusion" not in NavirAVSR(V, "av", **TINY).config  # older files keep loading as before


@pytest.fixture(scope="module")
def fusion_run(tmp_path_factory):
    """A tiny fusion av run with lost lips and microphone faults, its audio head from an audio model."""
    from navir_avsr.training.trainer import Trainer

    root = tmp_path_factory.mktemp("fusion")
    corpus = tiny_corpus(root / "cache")
    torch.manual_seed(0)
    audio = Trainer(tiny_train_config(root / "audio", modality="audio", epochs=1), corpus=corpus, progress=False)
    list(audio.steps())
    cfg = tiny_train_config(root / "av", model_kwargs=FUSED, video_loss_p=0.4, audio_fault_p=0.4, epochs=1,
                            init_encoders=(str(root / "audio" / "last.pt"),))
    t = Trainer(cfg, corpus=corpus, progress=False)
    before = {k: v.clone() for k, v in t.model.state_dict().items()}
    losses = list(t.steps())
    return root, corpus, t, losses, before


def test_a_fusion_run_trains_and_starts_its_audio_head_from_the_audio_model(fusion_run):
    from navir_avsr.model.modelio import load_model_file
    from navir_avsr.model.recognizer import Recognizer

    root, _, t, losses, before = fusion_run
    assert all(np.isfinite(losses)) and len(losses) == t.total_steps
    src = load_model_file(root / "audio" / "last.pt")["state_dict"]
    H = t.model.head.hidden
    torch.testing.assert_close(before["head.layers.0.fc.weight"][H:2 * H, t.model.video_encoder.dim:],
                               src["head.layers.0.fc.weight"])
    events = [e for e in map(__import__("json").loads, (root / "av" / "log.jsonl").read_text().splitlines())
              if e.get("event") == "init_encoders"]
    assert events and "audio head" in events[0]["parts"]
    rec = Recognizer.load(root / "av" / "last.pt")
    assert rec.fused
    a, f = speechlike(1.5), lips(1.5)
    assert rec.logits(a, 16000, f).shape[1] == V
    assert rec.recognize(a, 16000, f, use="audio").sentence in NAVIR.sentences


def test_a_fusion_model_quantizes_and_its_integer_path_agrees(fusion_run, tmp_path):
    from navir_avsr.model.nn.check import akd1000_problems
    from navir_avsr.model.recognizer import Recognizer
    from navir_avsr.training.trainer import Trainer

    root, corpus, *_ = fusion_run
    cfg = tiny_train_config(tmp_path / "qat", model_kwargs=FUSED, qat=True, init=str(root / "av" / "last.pt"),
                            epochs=1, max_clips=2)
    t = Trainer(cfg, corpus=corpus, progress=False)
    assert all(np.isfinite(list(t.steps())))
    assert akd1000_problems(t.model) == []
    fq, it = Recognizer.load(tmp_path / "qat" / "last.pt"), Recognizer.load(tmp_path / "qat" / "last.pt",
                                                                           backend="integer")
    a, f = speechlike(1.5), lips(1.5)
    x, y = fq.logits(a, 16000, f), it.logits(a, 16000, f)
    np.testing.assert_allclose(np.exp(x), np.exp(y), atol=0.05)
    assert it.recognize(a, 16000, f, use="video").sentence in NAVIR.sentences


def test_use_is_refused_for_a_model_with_one_head(tmp_path):
    from navir_avsr.model.recognizer import RecognitionError, Recognizer
    from tests.avsr_helpers import tiny_model_file

    rec = Recognizer.load(tiny_model_file(tmp_path / "m.pt"))
    with pytest.raises(RecognitionError, match="one head"):
        rec.recognize(speechlike(1.5), 16000, lips(1.5), use="audio")


def test_resuming_with_another_encoder_size_is_refused_by_name(fusion_run, tmp_path):
    from navir_avsr.training.trainer import Trainer

    root, corpus, *_ = fusion_run
    list(Trainer(tiny_train_config(tmp_path / "r", modality="audio", epochs=1, max_clips=2), corpus=corpus,
                 progress=False).steps())
    wider = {**TINY, "alpha_spec": 0.25}
    with pytest.raises(ValueError, match="alpha_spec"):
        Trainer(tiny_train_config(tmp_path / "r", modality="audio", epochs=2, max_clips=2, model_kwargs=wider),
                corpus=corpus, progress=False, resume=True)


def test_lost_streams_and_their_settings():
    from navir_avsr.training.augment import AUDIO_FAULTS, VIDEO_LOSSES, audio_fault, video_loss
    from navir_avsr.training.trainer import TrainConfig

    rng = np.random.default_rng(0)
    frames = lips(1.0)
    seen = set()
    for _ in range(40):
        out = video_loss(frames, rng)
        assert out.shape == frames.shape and out.dtype == np.uint8
        lost = [i for i in range(len(out)) if not np.array_equal(out[i], frames[i])]
        assert len(lost) >= 2
        seen.add(len(lost) == len(frames))
    assert seen == {True, False}  # whole clips and stretches
    audio = speechlike(1.0)
    for _ in range(20):
        a = audio_fault(audio, rng, None)
        assert a.shape == audio.shape and np.isfinite(a).all() and np.sqrt(np.mean(a ** 2)) > 1e-5
    assert len(VIDEO_LOSSES) == 5 and len(AUDIO_FAULTS) == 3
    with pytest.raises(ValueError, match="at most 1"):
        TrainConfig(video_loss_p=0.6, audio_fault_p=0.6)
    with pytest.raises(ValueError, match="av model"):
        TrainConfig(modality="audio", audio_fault_p=0.1)


def test_a_fusion_run_with_chatter_starts_its_audio_head_from_an_audio_model_without_the_filler(fusion_run, tmp_path):
    from navir_avsr.model.modelio import load_model_file
    from navir_avsr.training.trainer import Trainer

    root, corpus, *_ = fusion_run
    cfg = tiny_train_config(tmp_path / "av", model_kwargs=FUSED, epochs=1, chatter_p=0.2,
                            init_encoders=(str(root / "audio" / "last.pt"),))
    t = Trainer(cfg, corpus=corpus, progress=False)
    src = load_model_file(root / "audio" / "last.pt")["state_dict"]
    H, W = t.model.head.hidden, t.model.vocab_size
    assert W == V + 1
    second = t.model.head.layers[1].fc
    a = FUSION_HEADS.index("audio")
    # The audio head's words are the audio model's; its filler row is new.
    words = second.weight[a * W:a * W + V, a * H:(a + 1) * H].detach()
    torch.testing.assert_close(words, src["head.layers.1.fc.weight"])
    torch.testing.assert_close(second.bias[a * W:a * W + V].detach(), src["head.layers.1.fc.bias"])
