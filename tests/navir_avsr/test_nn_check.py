"""The AKD1000 compatibility checker rejects what the chip lacks, by layer name."""

import pytest
import torch
from torch import nn

from navir_avsr.model.nn import AkidaIncompatible, NavirAVSR, akd1000_problems, check_akd1000
from navir_avsr.model.nn.quant import set_quantized


class Host(nn.Module):
    """A small valid model with one slot for the layer under test."""

    def __init__(self, bad: nn.Module):
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(1, 8, 3, padding=1), nn.BatchNorm2d(8), nn.ReLU())
        self.offender = bad
        self.fc = nn.Linear(8, 4)


@pytest.mark.parametrize("bad, words", [
    (nn.Conv3d(1, 4, 3), "3-D convolution"),
    (nn.LSTM(8, 8), "recurrence (LSTM)"),
    (nn.GRU(8, 8), "recurrence (GRU)"),
    (nn.RNN(8, 8), "recurrence (RNN)"),
    (nn.LSTMCell(8, 8), "recurrence (LSTMCell)"),
    (nn.MultiheadAttention(8, 2), "attention (MultiheadAttention)"),
    (nn.TransformerEncoderLayer(8, 2, 16), "attention (TransformerEncoderLayer)"),
    (nn.Conv2d(8, 8, (1, 7)), "kernel 1x7"),
    (nn.Conv2d(8, 8, 9), "kernel 9x9"),
    (nn.MaxPool2d(3), "max pooling 3x3"),
    (nn.AvgPool2d(2), "average pooling"),
    (nn.Conv2d(8, 8, 3, dilation=2), "dilation"),
    (nn.Conv2d(8, 8, 3, groups=2), "grouped"),
    (nn.LayerNorm(8), "LayerNorm"),
    (nn.GELU(), "GELU"),
])
def test_rejects_forbidden_layer_by_name(bad, words):
    with pytest.raises(AkidaIncompatible) as e:
        check_akd1000(Host(bad))
    assert "'offender" in str(e.value) and words in str(e.value)


def test_accepts_allowed_generic_layers():
    ok = nn.Sequential(nn.Conv2d(1, 8, 3, stride=2), nn.ReLU6(), nn.MaxPool2d(2), nn.Conv2d(8, 8, 3, groups=8),
                       nn.Conv2d(8, 16, 1), nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Dropout(0.1), nn.Linear(16, 4))
    check_akd1000(ok)


@pytest.mark.parametrize("modality", ["audio", "video", "av"])
def test_navir_models_pass_float_and_quantized(modality):
    m = NavirAVSR(40, modality)
    check_akd1000(m)
    set_quantized(m, "hybrid")
    assert akd1000_problems(m) == []


def test_rejects_8bit_weights_past_the_first_layer():
    m = NavirAVSR(40, "video")
    set_quantized(m, "8/4/4")  # gives the video encoder's first conv 8-bit weights, but it reads activations
    with pytest.raises(AkidaIncompatible, match=r"video_encoder\.convs\.0.*8-bit weights past the first layer"):
        check_akd1000(m)
    set_quantized(m, "hybrid")
    m.head.layers[0].qconfig.w_bits = 8
    with pytest.raises(AkidaIncompatible, match=r"head\.layers\.0"):
        check_akd1000(m)


def test_rejects_float_layer_in_quantized_model():
    m = NavirAVSR(40, "audio")
    set_quantized(m, "hybrid")
    m.head.layers[1].qconfig = None
    with pytest.raises(AkidaIncompatible, match=r"head\.layers\.1.*float layer"):
        check_akd1000(m)


def test_reports_every_problem():
    m = nn.Sequential(nn.Conv3d(1, 2, 3), nn.LSTM(2, 2), nn.MaxPool2d(3))
    names = [n for n, _ in akd1000_problems(m)]
    assert names == ["0", "1", "2"]
    with pytest.raises(AkidaIncompatible, match="2 more"):
        check_akd1000(m)
    assert issubclass(AkidaIncompatible, ValueError)
    _ = torch  # torch imported for nn
