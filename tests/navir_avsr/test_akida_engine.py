"""The export to BrainChip's Akida engine: refusals without the engine, agreement and mapping with it.

Tests marked ``engine`` need the optional ``akida`` package (``pip install "navir[akida]"``)
and skip without it; the others check what navir does on its own: the engine's
parameter grid in the integer path, refusals that name the layer, and the install
hint when the engine is absent.
"""

import sys

import numpy as np
import pytest
import torch

from agents.cli import main as navir_main
from navir_avsr.model.features import FeatureConfig
from navir_avsr.model.nn import AkidaIncompatible, NavirAVSR
from navir_avsr.model.nn.akida_engine import (
    INSTALL_HINT,
    AkidaUnavailable,
    EngineExportError,
    build_parts,
    export_model,
    require_akida,
)
from navir_avsr.model.nn.integer import ACT_STEP_FRACTION_BITS, IntegerNavir, engine_params, run_layer
from navir_avsr.model.nn.quant import IntLayer, prepare_qat

V = 40
F, N, W = 10, 3, 18
FEATURES = FeatureConfig()

try:
    import akida  # noqa: F401

    HAVE_AKIDA = True
except ImportError:
    HAVE_AKIDA = False

engine = pytest.mark.skipif(not HAVE_AKIDA, reason="the optional akida engine is not installed")


def _batch(gen):
    h, w = FEATURES.frame_size
    frames = torch.randint(0, 256, (F, 1, h, w), generator=gen).float()
    idx = torch.clamp(torch.arange(N)[:, None] * 3 - 8 + torch.arange(W)[None], 0, F - 1)
    spec = torch.randint(0, 256, (N, 1, FEATURES.n_mels, FEATURES.audio_window), generator=gen).float()
    return frames, idx, spec


@pytest.fixture(scope="module")
def qmodel():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    m = NavirAVSR(V, "av").eval()
    for mod in m.modules():
        if isinstance(mod, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
            n = mod.num_features
            mod.running_mean.copy_(torch.rand(n, generator=gen) * 0.4 - 0.2)
            mod.running_var.copy_(torch.rand(n, generator=gen) * 1.5 + 0.5)
            mod.bias.data.copy_(torch.rand(n, generator=gen) * 0.4 - 0.1)
    prepare_qat(m, [_batch(gen) for _ in range(2)])
    return m.eval()


def _ints(batch):
    frames, idx, spec = batch
    return frames.numpy().astype(np.uint8), idx.numpy(), spec.numpy().astype(np.uint8)


# --- without the engine ------------------------------------------------------------------

def test_engine_params_keep_which_accumulators_fire():
    th = np.array([-3.5, 0.2, 7.0, 12.99])
    layer = IntLayer("l", "dense", (np.ones((4, 1), np.int8),), threshold=th,
                     act_step=np.array([1.03, 2.5, 0.01, 9.97]))
    t, units = engine_params(layer)
    assert t.dtype == units.dtype == np.int64
    acc = np.arange(-10, 30)[:, None]
    assert np.array_equal(acc > th, acc > t)  # the first level fires on exactly the same accumulators
    grid = 2**ACT_STEP_FRACTION_BITS
    assert np.array_equal(units, [16, 40, 1, 160])  # nearest 1/16, never below one unit
    t2, units2 = engine_params(layer, pool=6)
    assert np.array_equal(t2, np.floor(th * 6))
    assert np.array_equal(units2, np.maximum(np.rint(layer.act_step * 6 * grid), 1))


def test_run_layer_is_the_engine_formula():
    rng = np.random.default_rng(0)
    w = rng.integers(-7, 8, (5, 12)).astype(np.int8)
    layer = IntLayer("d", "dense", (w,), threshold=rng.uniform(-20, 20, 5), act_step=rng.uniform(0.3, 9, 5), a_bits=4)
    x = rng.integers(0, 16, (200, 12))
    t, units = engine_params(layer)
    acc = x.astype(np.int64) @ w.T.astype(np.int64)
    expect = np.clip(np.ceil((acc - t) / (units / 16)), 0, 15)  # float reference of the integer division
    assert np.array_equal(run_layer(layer, x), expect)
    assert 0 < np.count_nonzero(expect) < expect.size


def test_a_float_model_is_refused_with_a_layer_name():
    with pytest.raises(EngineExportError, match="layer 'image_encoder.backbone.blocks.conv_0' is float"):
        export_model(NavirAVSR(V, "av"), FEATURES)


def test_a_layer_the_chip_lacks_is_refused_with_its_name(qmodel):
    import copy

    m = copy.deepcopy(qmodel)
    m.head.layers.add_module("extra", torch.nn.LSTM(4, 4))
    with pytest.raises(AkidaIncompatible, match="layer 'head.layers.extra': recurrence"):
        export_model(m, FEATURES)
    imodel = IntegerNavir.from_model(qmodel)
    imodel.spec[3].stride = 3
    with pytest.raises(EngineExportError, match="spec_encoder.backbone.blocks.conv_3.*stride 3"):
        build_parts(imodel, FEATURES)  # refused before the engine is needed
    imodel = IntegerNavir.from_model(qmodel)
    imodel.head[0].w_bits = 8
    with pytest.raises(EngineExportError, match="layer 'head.layers.0': 8-bit weights"):
        build_parts(imodel, FEATURES)


def test_without_the_engine_the_install_command_is_given(qmodel, monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "akida", None)  # import akida now raises ImportError
    with pytest.raises(AkidaUnavailable, match="navir\\[akida\\]"):
        require_akida()
    with pytest.raises(AkidaUnavailable):
        export_model(qmodel, FEATURES)
    assert navir_main(["avsr", "export-akida", "--model", "av", "--out", str(tmp_path / "x")]) != 0
    assert INSTALL_HINT in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


# --- with the engine ----------------------------------------------------------------------

@engine
def test_every_layer_and_the_logits_agree_with_the_engine(qmodel):
    from navir_avsr.model.nn.akida_engine import EngineNavir, compare_layers

    parts = export_model(qmodel, FEATURES)
    assert list(parts.models) == ["image", "video", "spec", "head"]
    frames, idx, spec = _ints(_batch(torch.Generator().manual_seed(3)))
    agreement = compare_layers(parts, frames, idx, spec)
    names = [layer.name for chain in parts.layers.values() for layer in chain]
    assert list(agreement.counts) == names
    assert agreement.compared > 500_000 and agreement.differing == 0, agreement.to_dict()
    ours = IntegerNavir.from_model(qmodel)(frames, idx, spec)
    theirs = EngineNavir(parts)(frames, idx, spec)
    assert theirs.shape == (N, V) and np.array_equal(ours, theirs)


@engine
def test_a_wrong_export_would_be_caught(qmodel):
    """The check is sharp: an unflipped kernel (cross-correlation where the engine convolves) differs."""
    from navir_avsr.model.nn.akida_engine import compare_layers, single_layer_models

    parts = export_model(qmodel, FEATURES)
    single = single_layer_models(parts)
    name = "image_encoder.backbone.blocks.conv_1"
    layer = single[name].layers[-1]
    layer.variables["weights"] = np.ascontiguousarray(layer.variables["weights"][::-1, ::-1])
    frames, idx, spec = _ints(_batch(torch.Generator().manual_seed(4)))
    agreement = compare_layers(parts, frames, idx, spec, single=single)
    bad = {k for k, (d, _) in agreement.counts.items() if d}
    assert bad == {name}


@engine
def test_the_engine_rounds_act_step_down_to_sixteenths():
    """The fact behind engine_params: a step just above a grid point acts as that grid point."""
    import akida

    x = np.arange(256, dtype=np.uint8).reshape(1, 16, 16, 1)
    m = akida.Model()
    m.add(akida.InputConvolutional(input_shape=(16, 16, 1), kernel_size=(1, 1), filters=1, weights_bits=8,
                                   act_bits=4, padding=akida.Padding.Same))
    layer = m.layers[0]
    layer.variables["weights"] = np.ones((1, 1, 1, 1), np.int8)
    layer.variables["threshold"] = np.zeros(1, np.int32)
    layer.variables["act_step"] = np.array([10.12], np.float32)  # rounds down to 10.0625 = 161/16
    m.map(None)
    out = m.forward(x).reshape(-1)
    assert np.array_equal(out, np.clip(np.ceil(np.arange(256) / 10.0625), 0, 15))
    # 141 lies between 14 grid steps (140.875) and 14 exact ones (141.68): the grid fires level 15
    assert out[141] == 15 and np.ceil(141 / 10.12) == 14


@engine
def test_saved_parts_reload_and_map_onto_one_akd1000(qmodel, tmp_path):
    import akida

    from navir_avsr.model.nn.akida_engine import map_part, mapping_table

    parts = export_model(qmodel, FEATURES)
    paths = parts.save(tmp_path / "out")
    assert sorted(p.name for p in paths.values()) == ["head.fbz", "image.fbz", "spec.fbz", "video.fbz"]
    assert not list((tmp_path / "out").glob(".*tmp*"))
    frames, _, _ = _ints(_batch(torch.Generator().manual_seed(5)))
    again = akida.Model(str(paths["image"]))
    again.map(None)
    x = frames.transpose(0, 2, 3, 1)
    assert np.array_equal(again.forward(x), parts.models["image"].forward(x))
    mappings = [map_part(parts.models[p], p) for p in parts.models]
    for m in mappings:
        assert m.hw_only and m.hw_only_error is None, m
        assert 1 <= m.nps <= m.nps_all <= m.device_nps
        assert [row[0] for row in m.layers] == [layer.name for layer in parts.layers[m.part]]
    types = {row[0]: row[1] for m in mappings for row in m.layers}
    assert types["image_encoder.backbone.blocks.conv_0"] == "InputConvolutional"
    assert types["image_encoder.backbone.blocks.separable_4"] == "SeparableConvolutional"
    assert types["head.layers.1"] == "FullyConnected"
    table = mapping_table(mappings)
    assert "| all parts |" in table and f"{sum(m.nps for m in mappings)} of {mappings[0].device_nps}" in table
    assert parts.models["image"].forward(x).shape[0] == F  # still runnable after mapping


@engine
def test_the_cli_exports_the_shipped_model(tmp_path, capsys):
    import json

    out = tmp_path / "akida"
    assert navir_main(["avsr", "export-akida", "--model", "av", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| image |" in text and "| head |" in text
    report = json.loads((out / "mapping.json").read_text())
    assert [p["part"] for p in report["parts"]] == ["image", "video", "spec", "head"]
    assert all(p["hw_only"] for p in report["parts"])
    assert all((out / f"{p}.fbz").is_file() for p in ("image", "video", "spec", "head"))


@engine
def test_the_akida_backend_decodes_like_the_integer_one():
    from navir_avsr.model.recognizer import Recognizer

    rng = np.random.default_rng(0)
    audio = (0.05 * rng.standard_normal(16000 * 2)).astype(np.float32)
    a = Recognizer.load("audio", backend="integer").logits(audio, 16000, None)
    b = Recognizer.load("audio", backend="akida")
    assert b.info()["backend"] == "akida"
    assert np.array_equal(a, b.logits(audio, 16000, None))


@engine
def test_a_fusion_head_runs_on_the_engine_as_on_the_integer_path():
    """The fused, single-stream heads and gate are one pair of FullyConnected layers on the chip."""
    from navir_avsr.model.nn.akida_engine import EngineNavir, map_part

    torch.manual_seed(1)
    gen = torch.Generator().manual_seed(1)
    m = NavirAVSR(V, "av", fusion=True).eval()
    prepare_qat(m, [_batch(gen) for _ in range(2)])
    parts = export_model(m, FEATURES)
    frames, idx, spec = _ints(_batch(torch.Generator().manual_seed(6)))
    ours = IntegerNavir.from_model(m)(frames, idx, spec)
    theirs = EngineNavir(parts)(frames, idx, spec)
    assert theirs.shape == (N, 3 * V + 3) and np.array_equal(ours, theirs)
    head = map_part(parts.models["head"], "head")
    assert head.hw_only and [row[1] for row in head.layers] == ["FullyConnected", "FullyConnected"]


@engine
def test_an_encoder_too_big_for_the_chip_is_refused_at_export_with_its_layer(tmp_path, capsys):
    """A spectrogram encoder at 1.5x AkidaNet's width needs more NPs than an AKD1000 has: nothing is written."""
    from navir_avsr.lang.grammar import NAVIR
    from navir_avsr.model.decode import Vocab
    from navir_avsr.model.modelio import save_model_file
    from navir_avsr.training.trainer import model_config

    torch.manual_seed(0)
    m = NavirAVSR(len(Vocab(NAVIR)), "audio", alpha_spec=1.5).eval()
    with torch.no_grad():  # full-range weights and no bias: values the engine's formats hold, so the size decides
        for mod in m.modules():
            if isinstance(mod, (torch.nn.Conv2d, torch.nn.Linear)):
                mod.weight.uniform_(-1, 1)
                if mod.bias is not None:
                    mod.bias.zero_()
    prepare_qat(m, [{"spec": torch.randint(0, 256, (4, 1, FEATURES.n_mels, FEATURES.audio_window)).float()}])
    with torch.no_grad():
        for mod in m.modules():
            if hasattr(mod, "act_max"):
                mod.act_max.fill_(6.0)
    path = save_model_file(tmp_path / "wide.pt", m, model_config(m, FEATURES, "hybrid"))
    out = tmp_path / "akida"
    assert navir_main(["avsr", "export-akida", "--model", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "the spec part does not fit an AKD1000 in hardware" in err and "spec_encoder.backbone.blocks." in err
    assert "Not enough hardware components" in err and not out.exists()
