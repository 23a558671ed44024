"""QAT, BN folding, export and the integer path.

Tolerance of the integer vs fake-quant agreement: both compute the same
``ceil`` of the same real number, but the fake-quant path forms it in float32
(``z/step - 1/2`` from a float convolution) and the integer path in exact
integers and float64 (``(acc - threshold)/act_step``).  When that number lies
within float32 rounding (~1e-6 relative) of an integer, the two may land one
step apart.  The integer path also uses the engine's parameters
(``engine_params``: threshold rounded down to an integer, step rounded to a
multiple of 1/16), which moves the k-th level's boundary by up to k/32
accumulator units; with the random model's small steps (single digits in
``conv_1``) that flips about 0.7 % of that layer's activations.  So per layer
(same integer input to both) we allow at most 1 % of activations to differ,
and by one step only; end to end, where such flips
propagate, the logits must agree in argmax on at least 95 % of windows and
differ by at most 5 % of their range.
"""

import numpy as np
import pytest
import torch

from navir_avsr.model.nn import NavirAVSR
from navir_avsr.model.nn.integer import IntegerNavir, run_layer
from navir_avsr.model.nn.layers import AkidaConv, AkidaDense, AkidaSeparable, fake_quant_act, weight_scale
from navir_avsr.model.nn.quant import export_blocks, firing_rates, prepare_qat, qat_blocks, set_quantized

V = 40
F, N, W = 12, 4, 18


def _batch(gen):
    frames = torch.randint(0, 256, (F, 1, 32, 64), generator=gen).float()
    idx = torch.clamp(torch.arange(N)[:, None] * 3 - 8 + torch.arange(W)[None], 0, F - 1)
    spec = torch.randint(0, 256, (N, 1, 112, 60), generator=gen).float()
    return frames, idx, spec


def _randomise_bn(model, gen):
    for m in model.modules():
        if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
            n = m.num_features
            m.running_mean.copy_(torch.rand(n, generator=gen) * 0.4 - 0.2)
            m.running_var.copy_(torch.rand(n, generator=gen) * 1.5 + 0.5)
            m.weight.data.copy_(torch.rand(n, generator=gen) + 0.5)
            m.bias.data.copy_(torch.rand(n, generator=gen) * 0.4 - 0.1)


@pytest.fixture(scope="module")
def qmodel():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    m = NavirAVSR(V, "av").eval()
    _randomise_bn(m, gen)
    prepare_qat(m, [_batch(gen) for _ in range(2)])
    return m.eval()


def test_bn_folding_is_exact():
    torch.manual_seed(1)
    gen = torch.Generator().manual_seed(1)
    blocks = [AkidaConv(3, 8, 3, 2), AkidaSeparable(8, 16, 3, 1), AkidaDense(16, 8, pool=True, bn=True)]
    x = torch.randn(2, 3, 9, 10)
    for b in blocks:
        _randomise_bn(b, gen)
        b.eval()
        with torch.no_grad():
            ref = b(x)
            (w, *rest), bias = b.folded()
            if isinstance(b, AkidaConv):
                from navir_avsr.model.nn.layers import same_pad
                z = torch.nn.functional.conv2d(same_pad(x, 3, 2), w, bias, 2)
            elif isinstance(b, AkidaSeparable):
                y = torch.nn.functional.conv2d(x, w, None, 1, 1, 1, b.dw.groups)
                z = torch.nn.functional.conv2d(y, rest[0], bias)
            else:
                z = torch.nn.functional.linear(x.mean(dim=(2, 3)), w, bias)
            torch.testing.assert_close(torch.relu(z) if b.act == "relu" else torch.nn.functional.relu6(z), ref,
                                       rtol=1e-5, atol=1e-5)
        x = ref


def test_same_padding_is_tensorflow_style():
    from navir_avsr.model.nn.layers import same_pad
    x = torch.ones(1, 1, 4, 6)
    p = same_pad(x, 3, 2)
    assert p.shape == (1, 1, 5, 7)
    assert p[0, 0, 0].sum() == 6 and p[0, 0, -1].sum() == 0  # no top pad, bottom pad
    assert p[0, 0, :, 0].sum() == 4 and p[0, 0, :, -1].sum() == 0


def test_hybrid_scheme_and_weight_ranges(qmodel):
    for module, first_bits in [("image_encoder", 8), ("spec_encoder", 8), ("video_encoder", 4), ("head", 4)]:
        layers = export_blocks(getattr(qmodel, module), 1 / 255)
        assert [layer.w_bits for layer in layers] == [first_bits] + [4] * (len(layers) - 1)
        for layer in layers:
            lim = 127 if layer.w_bits == 8 else 7
            for w in layer.weights:
                assert w.dtype == np.int8 and w.min() >= -lim and w.max() <= lim
                assert w.max() == lim or w.min() == -lim  # the scale uses the full range
    assert qmodel.image_encoder.backbone.blocks.conv_0.is_input_layer
    assert all(b.qconfig.a_bits == 4 for _, b in qat_blocks(qmodel))


def test_fake_quant_values_on_the_grid(qmodel):
    gen = torch.Generator().manual_seed(5)
    outs = {}
    hooks = [b.register_forward_hook(lambda m, i, o, n=n: outs.__setitem__(n, (m, o))) for n, b in qat_blocks(qmodel)]
    with torch.no_grad():
        qmodel(*_batch(gen))
    for h in hooks:
        h.remove()
    for name, (b, o) in outs.items():
        if b.act == "none":
            continue
        q = o / (b.act_max / 15)
        assert torch.allclose(q, q.round(), atol=1e-3), name
        assert q.min() >= 0 and q.max() <= 15 + 1e-3, name
    w = qmodel.head.layers[0].folded()[0][0]
    s = weight_scale(w, 4, True)
    from navir_avsr.model.nn.layers import fake_quant_weight
    q = fake_quant_weight(w, 4) / s
    assert torch.allclose(q, q.round(), atol=1e-4) and q.abs().max() <= 7 + 1e-4


def test_straight_through_gradients(qmodel):
    gen = torch.Generator().manual_seed(6)
    z = torch.linspace(-1, 8, 50, requires_grad=True)
    fake_quant_act(z, 6.0, 4).sum().backward()
    assert torch.equal(z.grad, ((z > 0) & (z < 6)).float())  # clipped-ReLU STE
    qmodel.train()
    try:
        qmodel.zero_grad()
        qmodel(*_batch(gen)).logsumexp(-1).sum().backward()
        g = qmodel.head.layers[0].fc.weight.grad
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0
        assert qmodel.spec_encoder.backbone.blocks.conv_0.conv.weight.grad.abs().sum() > 0
    finally:
        qmodel.eval()
        qmodel.zero_grad()


def test_integer_path_agrees_layer_by_layer(qmodel):
    gen = torch.Generator().manual_seed(7)
    imodel = IntegerNavir.from_model(qmodel)
    io = {}
    hooks = [b.register_forward_hook(lambda m, i, o, n=n: io.__setitem__(n, (i[0], o))) for n, b in qat_blocks(qmodel)]
    with torch.no_grad():
        qmodel(*_batch(gen))
    for h in hooks:
        h.remove()
    checked = 0
    for layer in imodel.layers():
        inp, out = io[layer.name]
        x = torch.round(inp / layer.in_scale).numpy()
        assert np.allclose(x * layer.in_scale, inp.numpy(), atol=1e-4 * max(1.0, float(inp.abs().max())))
        y = run_layer(layer, x)
        if layer.a_bits == 0:
            np.testing.assert_allclose(y, out.numpy(), rtol=1e-4, atol=1e-4)
            continue
        ref = np.rint(out.numpy() / layer.out_unit)
        diff = np.abs(y.astype(np.int64) - ref)
        assert diff.max() <= 1, layer.name
        assert (diff > 0).mean() <= 0.01, (layer.name, (diff > 0).mean())
        assert 0 < np.count_nonzero(y) < y.size, f"{layer.name}: degenerate activations make a weak test"
        checked += 1
    assert checked == len(imodel.layers()) - 1


@pytest.mark.parametrize("training_path", [False, True])
def test_integer_path_agrees_end_to_end(qmodel, training_path):
    """Both torch paths: the QAT training forward (autograd on) and the cached inference one."""
    gen = torch.Generator().manual_seed(8)
    imodel = IntegerNavir.from_model(qmodel)
    frames, idx, spec = _batch(gen)
    with torch.set_grad_enabled(training_path):
        fake = qmodel(frames, idx, spec).detach().numpy()
    ints = imodel(frames.numpy().astype(np.uint8), idx.numpy(), spec.numpy().astype(np.uint8))
    assert ints.shape == fake.shape == (N, V)
    assert (ints.argmax(1) == fake.argmax(1)).mean() >= 0.95
    assert np.abs(ints - fake).max() <= 0.05 * (fake.max() - fake.min())


def test_firing_rates_match_between_paths(qmodel):
    gen = torch.Generator().manual_seed(9)
    frames, idx, spec = _batch(gen)
    torch_rates = firing_rates(qmodel, [(frames, idx, spec)])
    imodel = IntegerNavir.from_model(qmodel)
    imodel(frames.numpy().astype(np.uint8), idx.numpy(), spec.numpy().astype(np.uint8), record=True)
    int_rates = imodel.firing_rates()
    assert set(torch_rates) == set(int_rates)
    for k, r in torch_rates.items():
        assert 0.0 < r < 1.0
        assert abs(r - int_rates[k]) <= 0.005, k


def test_export_needs_quantized_model():
    m = NavirAVSR(V, "audio")
    with pytest.raises(ValueError, match="quantized"):
        IntegerNavir.from_model(m)
    with pytest.raises(ValueError, match="quantized"):
        firing_rates(m, [])
    set_quantized(m, "hybrid")
    set_quantized(m, None)
    assert all(b.qconfig is None for _, b in qat_blocks(m))


def test_calibration_sets_relu_ranges(qmodel):
    for name, b in qat_blocks(qmodel):
        if b.act == "relu":
            assert 0 < float(b.act_max) < 1e3, name
        elif b.act == "relu6":
            assert float(b.act_max) == 6.0, name


def test_inference_cache_follows_weight_updates():
    torch.manual_seed(4)
    b = AkidaDense(6, 3, act="relu6").eval()
    x = torch.rand(2, 6)
    with torch.no_grad():
        y0 = b(x).clone()
        b.fc.bias.add_(1.0)  # in place, like an optimizer step
        y1 = b(x).clone()
        b.fc.weight.data = torch.zeros(3, 6)  # a replaced tensor
        y2 = b(x).clone()
    assert not torch.equal(y0, y1)
    torch.testing.assert_close(y2, torch.nn.functional.relu6(b.fc.bias).expand(2, 3))


def test_integer_model_file_round_trip(qmodel, tmp_path):
    gen = torch.Generator().manual_seed(10)
    imodel = IntegerNavir.from_model(qmodel)
    path = tmp_path / "av.npz"
    imodel.save(path)
    again = IntegerNavir.load(path)
    frames, idx, spec = _batch(gen)
    args = (frames.numpy().astype(np.uint8), idx.numpy(), spec.numpy().astype(np.uint8))
    np.testing.assert_array_equal(imodel(*args), again(*args))
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="not a"):
        IntegerNavir.load(bad)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a NAVIR integer model"):
        IntegerNavir.load(tmp_path / "other.npz")
