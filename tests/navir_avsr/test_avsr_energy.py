"""Energy arithmetic: MAC counts against hand-computed values, E_ANN and E_SNN with the paper's constants."""

import pytest
import torch

from navir_avsr.model.features import extract
from navir_avsr.model.nn.layers import AkidaConv, AkidaDense, AkidaSeparable
from navir_avsr.model.nn.navir import NavirAVSR
from navir_avsr.training.energy import E_AC_SNN_PJ, E_MAC_ANN_PJ, EnergyEstimate, count_macs, energy_table, estimate
from tests.avsr_helpers import TINY, lips, speechlike


def test_block_macs_by_hand():
    torch.set_num_threads(1)
    net = torch.nn.Sequential(AkidaConv(1, 8, 3, 2), AkidaSeparable(8, 16, 3, 1), AkidaDense(16, 10, pool=True))
    macs = count_macs(net, torch.zeros(2, 1, 32, 64))
    conv = 16 * 32 * 8 * (1 * 3 * 3)  # 'same' stride 2: 16 x 32 outputs, 8 filters of 1x3x3
    sep = 16 * 32 * 8 * 9 + 16 * 32 * 8 * 16  # depthwise 3x3 on 8 channels + pointwise 8 -> 16
    dense = 16 * 10
    assert list(macs.values()) == [conv, sep, dense]


def test_energy_formulas():
    e = EnergyEstimate("m", "video", 1000, 2_000_000, 25, 50_000_000, 40_000_000, 0.25, {})
    assert e.e_ann_j == pytest.approx(50e6 * 3.7e-12)
    assert e.e_snn_j == pytest.approx(50e6 * 0.25 * 0.9e-12)
    d = e.to_dict()
    assert d["ratio"] == pytest.approx(3.7 / (0.25 * 0.9)) and d["gflops_per_sentence"] == pytest.approx(0.1)
    assert E_MAC_ANN_PJ == 3.7 and E_AC_SNN_PJ == 0.9
    assert "13.17" in energy_table([e]) and "| m |" in energy_table([e])


def test_estimate_counts_windows_and_shared_frames():
    from navir_avsr.model.decode import Vocab

    torch.manual_seed(0)
    m = NavirAVSR(len(Vocab()), "av", **TINY).eval()
    f = extract(speechlike(3.0), 16000, lips(3.0))
    e = estimate(m, f)
    p = e.parts
    W = f.frame_index.shape[1]
    assert e.windows == f.n_windows == 25
    assert e.macs_per_window == W * p["image_encoder_per_frame"] + p["video_encoder_per_window"] \
        + p["spec_encoder_per_window"] + p["head_per_window"]
    assert e.macs_per_sentence == 25 * e.macs_per_window
    assert e.macs_per_sentence_shared_frames == 75 * p["image_encoder_per_frame"] + 25 * (
        p["video_encoder_per_window"] + p["spec_encoder_per_window"] + p["head_per_window"])
    assert e.firing_rate is None and e.e_snn_j is None  # float model: no events to count


def test_qat_model_gets_a_measured_firing_rate():
    from navir_avsr.model.decode import Vocab
    from navir_avsr.model.nn.navir import model_inputs
    from navir_avsr.model.nn.quant import prepare_qat

    torch.manual_seed(0)
    m = NavirAVSR(len(Vocab()), "audio", **TINY)
    f = extract(speechlike(2.0), 16000, None)
    batch = model_inputs(m, [f])[0]
    prepare_qat(m, [batch])
    e = estimate(m, f, rate_batches=[batch])
    assert 0.0 < e.firing_rate < 1.0
    assert e.e_snn_j == pytest.approx(e.macs_per_sentence * e.firing_rate * 0.9e-12)
