"""NavirAVSR: shapes per modality, AkidaNet layout, frame-embedding reuse, collate."""

import numpy as np
import pytest
import torch

from navir_avsr.model.features import extract
from navir_avsr.model.nn import AkidaNet, NavirAVSR
from navir_avsr.model.nn.akidanet import akidanet_layout
from navir_avsr.model.nn.navir import collate

V = 40


def _clip(seconds, seed):
    rng = np.random.default_rng(seed)
    audio = (0.05 * rng.standard_normal(int(seconds * 16000))).astype(np.float32)
    frames = rng.integers(0, 256, (int(seconds * 25), 44, 88), dtype=np.uint8)
    return extract(audio, 16000, frames)


def test_akidanet_layout_strides_and_widths():
    layout = akidanet_layout(1.0)
    assert [n for n, *_ in layout] == [f"conv_{i}" for i in range(4)] + [f"separable_{i}" for i in range(4, 14)]
    strided = [n for n, _, _, s in layout if s == 2]
    assert strided == ["conv_0", "conv_2", "separable_4", "separable_6", "separable_12"]
    assert layout[0][2] == 32 and layout[-1][2] == 1024
    assert akidanet_layout(0.25)[-1][2] == 256
    net = AkidaNet(0.25).eval()
    assert net(torch.zeros(2, 1, 32, 64)).shape == (2, 256, 1, 2)
    assert net(torch.zeros(2, 1, 112, 60)).shape == (2, 256, 4, 2)


@pytest.mark.parametrize("modality", ["audio", "video", "av"])
def test_logits_per_window(modality):
    torch.manual_seed(0)
    m = NavirAVSR(V, modality).eval()
    x, counts = collate([_clip(2.0, 0)])
    with torch.no_grad():
        out = m(**x)
    assert out.shape == (counts[0], V) == (17, V)
    assert torch.isfinite(out).all()


def test_missing_stream_is_a_clear_error():
    m = NavirAVSR(V, "av").eval()
    x, _ = collate([_clip(1.0, 0)])
    with pytest.raises(ValueError, match="spectrogram"):
        m(frames=x["frames"], frame_index=x["frame_index"])
    with pytest.raises(ValueError, match="modality"):
        NavirAVSR(V, "audio+video")


def test_frame_embeddings_reused_exactly():
    """Encoding each frame once and gathering equals encoding every window's frames anew."""
    torch.manual_seed(1)
    m = NavirAVSR(V, "video").eval()
    x, _ = collate([_clip(1.5, 2)])
    with torch.no_grad():
        shared = m(**x)
        per_window = []
        for row in x["frame_index"]:
            emb = m.encode_frames(x["frames"][row])  # this window's frames, encoded again
            per_window.append(m.head(m.video_encoder(emb[None])))
    torch.testing.assert_close(shared, torch.cat(per_window), rtol=1e-4, atol=1e-5)


def test_collate_batches_clips_in_order():
    torch.manual_seed(2)
    m = NavirAVSR(V, "av").eval()
    a, b = _clip(1.5, 3), _clip(2.5, 4)
    x, counts = collate([a, b])
    assert counts == [a.n_windows, b.n_windows]
    with torch.no_grad():
        both = m(**x)
        alone = torch.cat([m(**collate([a])[0]), m(**collate([b])[0])])
    torch.testing.assert_close(both, alone, rtol=1e-4, atol=1e-5)


def test_trains_one_step_with_ctc():
    torch.manual_seed(3)
    m = NavirAVSR(V, "av")
    x, counts = collate([_clip(1.2, 5), _clip(1.2, 6)])  # 10 windows each, 7 tokens
    logp = m(**x).log_softmax(-1)
    target = torch.tensor([1, 2, 3, 4, 5, 2, 6])
    seqs = torch.split(logp, counts)
    loss = torch.nn.functional.ctc_loss(torch.stack(seqs, 1), torch.cat([target, target]), torch.tensor(counts),
                                        torch.tensor([7, 7]))
    loss.backward()
    assert torch.isfinite(loss)
    assert m.image_encoder.backbone.blocks.conv_0.conv.weight.grad.abs().sum() > 0
    assert m.spec_encoder.backbone.blocks.conv_0.conv.weight.grad.abs().sum() > 0


def test_config_round_trip_and_predict():
    torch.manual_seed(4)
    m = NavirAVSR(V, "video", alpha_image=0.25, video_dim=64)
    m2 = NavirAVSR.from_config(m.config)
    m2.load_state_dict(m.state_dict())
    clip = _clip(1.0, 7)
    out = m.predict(clip)
    assert m.training  # mode restored
    assert out.shape == (clip.n_windows, V)
    np.testing.assert_allclose(out, m2.predict(clip), rtol=1e-5, atol=1e-6)
    audio_model = NavirAVSR(V, "audio")
    assert audio_model.predict(clip).shape == (clip.n_windows, V)  # frames ignored
