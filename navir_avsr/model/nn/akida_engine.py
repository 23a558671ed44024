"""The exported integer model on BrainChip's own engine (``akida``, an optional extra).

:func:`build_parts` turns an :class:`~navir_avsr.model.nn.integer.IntegerNavir`
into Akida IP v1 models, the generation of the AKD1000, one per part of the
recognizer: ``image`` (per lip frame), ``video`` (per window of frame
embeddings), ``spec`` (per spectrogram window) and ``head`` (per window).
Gathering a window's frames and concatenating the two embeddings stay on the
host, as they do in :class:`IntegerNavir`.

How navir's layers become engine layers (docs/akida.md has the checks):

* layout: torch (N, C, H, W) is the engine's (N, X, Y, C) with X = H, Y = W;
  weights (O, C, kh, kw) become (kh, kw, C, O);
* an input layer is an ``InputConvolutional`` (a cross-correlation, as in
  torch); a later convolution is a ``Convolutional`` and a separable one a
  ``SeparableConvolutional``, both true convolutions, so their spatial kernels
  are flipped;
* a dense layer after a global pool is a ``FullyConnected`` over the whole
  (X, Y, C) map with its weights repeated at every position: the engine then
  sums ``w . x`` over positions, which is the integer path's spatial sum
  followed by the dense product;
* thresholds and steps are :func:`~navir_avsr.model.nn.integer.engine_params`,
  which the integer path uses too;
* the logits layer is a ``FullyConnected`` without activation; the host
  applies its scale and bias to the engine's integer potentials.

The engine is proprietary: navir never ships it.  Every function here imports
it on first use and raises :class:`AkidaUnavailable`, with the install
command, when it is absent.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navir_avsr.errors import NavirError

from .integer import ACT_STEP_FRACTION_BITS, PARTS, IntegerNavir, accumulate, engine_params, run_layer, run_parts
from .quant import IntLayer

__all__ = [
    "AkidaUnavailable",
    "EngineExportError",
    "INSTALL_HINT",
    "require_akida",
    "AkidaParts",
    "export_model",
    "check_layers",
    "build_parts",
    "to_engine_layout",
    "from_engine_layout",
    "EngineNavir",
    "LayerAgreement",
    "single_layer_models",
    "compare_layers",
    "map_part",
    "PartMapping",
    "mapping_table",
]

INSTALL_HINT = 'pip install "navir[akida]"  (BrainChip\'s akida engine, proprietary licence, numpy only)'


class AkidaUnavailable(NavirError, ImportError):
    """The optional ``akida`` package is not installed (the message says how to install it)."""


class EngineExportError(NavirError, ValueError):
    """A model that cannot become Akida v1 layers; the message names the layer."""


def require_akida():
    """The ``akida`` module, or :class:`AkidaUnavailable` with the install command."""
    try:
        import akida
    except ImportError as exc:
        raise AkidaUnavailable(f"the Akida engine is not installed ({exc}); install the extra: "
                               f"{INSTALL_HINT}") from None
    return akida


def to_engine_layout(x: np.ndarray) -> np.ndarray:
    """(N, C, H, W) or (N, C) -> the engine's (N, X, Y, C) (a dense input becomes (N, 1, 1, C))."""
    x = np.asarray(x)
    if x.ndim == 2:
        return x[:, None, None, :]
    return np.ascontiguousarray(x.transpose(0, 2, 3, 1))


def from_engine_layout(y: np.ndarray, dense: bool) -> np.ndarray:
    """The engine's (N, X, Y, C) -> (N, C, X, Y), or (N, C) for a dense output."""
    y = np.asarray(y)
    if dense:
        return y.reshape(y.shape[0], -1)
    return y.transpose(0, 3, 1, 2)


def _part_inputs(layers: Mapping[str, list[IntLayer]], features) -> dict[str, tuple[tuple[int, int, int], int]]:
    """Each part's torch input shape (C, H, W) per sample and input bits, from the layers and a feature config."""
    out = {}
    if "image" in layers:
        out["image"] = ((1, *features.frame_size), 8)
        emb = layers["image"][-1]
        out["video"] = ((emb.weights[0].shape[0], features.video_window, 1), emb.a_bits)
    if "spec" in layers:
        out["spec"] = ((1, features.n_mels, features.audio_window), 8)
    ends = [layers[p][-1] for p in ("video", "spec") if p in layers]
    out["head"] = ((sum(e.weights[0].shape[0] for e in ends), 1, 1), max(e.a_bits for e in ends))
    return {p: out[p] for p in layers}


@dataclass
class AkidaParts:
    """Akida v1 models of a recognizer's parts, with the navir layers each was built from.

    Attributes:
        models: part name -> ``akida.Model`` (parts the modality lacks are absent).
        layers: part name -> the :class:`IntLayer` list, in order.
        inputs: part name -> (torch input shape (C, H, W) per sample, input bits).
        modality: the recognizer's modality.
    """

    models: dict[str, object]
    layers: dict[str, list[IntLayer]]
    inputs: dict[str, tuple[tuple[int, int, int], int]]
    modality: str
    meta: dict = field(default_factory=dict)

    def save(self, out: str | os.PathLike) -> dict[str, Path]:
        """Write each part as ``<out>/<part>.fbz`` (the engine's own format); returns the paths."""
        from navir_avsr.runtime.atomic import atomic_write

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        paths = {}
        for part, model in self.models.items():
            path = out / f"{part}.fbz"
            atomic_write(path, lambda tmp, model=model: model.save(str(tmp)))
            paths[part] = path
        return paths


def _shape_after(layer: IntLayer, shape: tuple[int, int, int]) -> tuple[int, int, int]:
    c, h, w = shape
    if layer.kind == "dense":
        return (layer.weights[0].shape[0], 1, 1)
    out = layer.weights[-1].shape[0]
    s = layer.stride
    return (out, -(-h // s), -(-w // s))


def check_layers(imodel: IntegerNavir) -> None:
    """Refuse, naming the layer, anything in ``imodel`` that has no Akida v1 layer (needs no engine).

    Raises:
        EngineExportError: a layer of an unknown kind, a kernel or stride the chip
            lacks, an input layer that is not a full convolution, weights or
            activations wider than the chip allows.
    """
    for part in PARTS:
        for i, layer in enumerate(getattr(imodel, part) or ()):
            _check_layer(layer, i == 0 and part in ("image", "spec"))


def _check_layer(layer: IntLayer, first: bool) -> None:
    if layer.kind not in ("conv", "separable", "dense"):
        raise EngineExportError(f"layer {layer.name!r}: kind {layer.kind!r} has no Akida v1 layer")
    if layer.kind != "dense" and (layer.kernel not in (1, 3, 5, 7) or layer.stride not in (1, 2)):
        raise EngineExportError(f"layer {layer.name!r}: kernel {layer.kernel} stride {layer.stride} "
                                f"is not an Akida v1 convolution (kernel 1/3/5/7, stride 1/2)")
    if first and layer.is_input_layer and layer.kind != "conv":
        raise EngineExportError(f"layer {layer.name!r}: an input layer must be a full convolution")
    if layer.w_bits > (8 if (first and layer.is_input_layer) else 4):
        raise EngineExportError(f"layer {layer.name!r}: {layer.w_bits}-bit weights "
                                f"({'8' if layer.is_input_layer else '4'} at most here)")
    if layer.a_bits not in (0, 1, 2, 4):
        raise EngineExportError(f"layer {layer.name!r}: {layer.a_bits}-bit activations (1, 2 or 4)")


def _engine_layer(akida, layer: IntLayer, in_shape: tuple[int, int, int], first: bool):
    """One engine layer (not yet in a model) and the variables to set once it is (``layer`` already checked)."""
    c, h, w = in_shape
    act = layer.a_bits > 0
    common = dict(name=layer.name, activation=act)
    if act:
        common["act_bits"] = layer.a_bits
    if layer.kind == "conv":
        (wt,) = layer.weights
        kernel = wt.transpose(2, 3, 1, 0)  # (O, C, kh, kw) -> (kh, kw, C, O)
        conv = dict(kernel_size=(layer.kernel, layer.kernel), filters=wt.shape[0], padding=akida.Padding.Same,
                    kernel_stride=(layer.stride, layer.stride), weights_bits=layer.w_bits, **common)
        if first and layer.is_input_layer:
            engine = akida.InputConvolutional(input_shape=(h, w, c), **conv)
        else:
            engine = akida.Convolutional(**conv)
            kernel = kernel[::-1, ::-1]  # a true convolution
        variables = {"weights": kernel}
    elif layer.kind == "separable":
        dw, pw = layer.weights
        engine = akida.SeparableConvolutional(kernel_size=(layer.kernel, layer.kernel), filters=pw.shape[0],
                                              padding=akida.Padding.Same, kernel_stride=(layer.stride, layer.stride),
                                              weights_bits=layer.w_bits, **common)
        variables = {"weights": dw.transpose(2, 3, 0, 1)[::-1, ::-1],  # (C, 1, k, k) -> (k, k, C, 1), flipped
                     "weights_pw": pw.transpose(2, 3, 1, 0)}  # (O, C, 1, 1) -> (1, 1, C, O)
    else:
        (wt,) = layer.weights
        positions = h * w if layer.pool else 1
        if not layer.pool and h * w != 1:
            raise EngineExportError(f"layer {layer.name!r}: a dense layer without a pool needs a flat input, "
                                    f"got {h}x{w}x{c}")
        engine = akida.FullyConnected(units=wt.shape[0], weights_bits=layer.w_bits, **common)
        # (O, C) repeated at every (x, y); the engine flattens (X, Y, C) with C slowest
        # (row c*X*Y + y*X + x), so each channel's weight repeats over a run of positions.
        variables = {"weights": np.repeat(wt.T, positions, axis=0)[None, None]}
    pool = h * w if layer.kind == "dense" and layer.pool else 1
    if act:
        threshold, step_units = engine_params(layer, pool)
        if np.abs(threshold).max(initial=0) >= 2**31:
            raise EngineExportError(f"layer {layer.name!r}: a threshold beyond int32")
        variables["threshold"] = threshold.astype(np.int32)
        variables["act_step"] = (step_units / 2**ACT_STEP_FRACTION_BITS).astype(np.float32)
    variables = {k: np.ascontiguousarray(v.astype(np.float32 if k == "act_step" else
                                                  (np.int32 if k == "threshold" else np.int8)))
                 for k, v in variables.items()}
    return engine, variables


def _model(akida, layers: list[IntLayer], in_shape: tuple[int, int, int], in_bits: int, first: bool):
    """An ``akida.Model`` of ``layers`` reading (C, H, W) inputs of ``in_bits`` bits (``first``: raw uint8)."""
    model = akida.Model()
    c, h, w = in_shape
    if not (first and layers[0].is_input_layer):
        model.add(akida.InputData(input_shape=(h, w, c), input_bits=in_bits, name=f"{layers[0].name}.input"))
    shape = in_shape
    for i, layer in enumerate(layers):
        engine, variables = _engine_layer(akida, layer, shape, first and i == 0)
        model.add(engine)
        added = model.layers[-1]
        for k, v in variables.items():
            added.variables[k] = v
        shape = _shape_after(layer, shape)
    return model


def export_model(model, features) -> AkidaParts:
    """Akida v1 models of a QAT :class:`~navir_avsr.model.nn.NavirAVSR` (checked first, engine second).

    Raises:
        AkidaIncompatible: a layer the AKD1000 lacks (:func:`~navir_avsr.model.nn.check.check_akd1000`).
        EngineExportError: a float layer (the first one named): the chip runs only
            quantized layers, so export a QAT model (``navir avsr train --qat``).
        AkidaUnavailable: the model is fine but ``akida`` is not installed.
    """
    from .check import check_akd1000
    from .quant import qat_blocks

    check_akd1000(model)
    floating = [name for name, b in qat_blocks(model) if not b.quantized]
    if floating:
        raise EngineExportError(f"layer {floating[0]!r} is float (not quantized): the AKD1000 runs quantized "
                                f"layers only; export a QAT model (navir avsr train --qat)")
    return build_parts(IntegerNavir.from_model(model), features)


def build_parts(imodel: IntegerNavir, features) -> AkidaParts:
    """Akida v1 models of every part of ``imodel`` (inputs shaped by ``features``, a ``FeatureConfig``).

    Raises:
        EngineExportError: a layer the AKD1000 lacks (named; checked before the engine is needed).
        AkidaUnavailable: ``akida`` is not installed.
    """
    check_layers(imodel)
    akida = require_akida()
    layers = {part: getattr(imodel, part) for part in PARTS if getattr(imodel, part)}
    inputs = _part_inputs(layers, features)
    models = {part: _model(akida, chain, *inputs[part], part in ("image", "spec")) for part, chain in layers.items()}
    return AkidaParts(models, layers, inputs, imodel.modality, meta={"akida": getattr(akida, "__version__", "?")})


# --- running and agreement ------------------------------------------------------------------

def _engine_forward(model, x_torch: np.ndarray, dense_out: bool) -> np.ndarray:
    """One engine model on a torch-layout integer batch; the output back in torch layout."""
    x = to_engine_layout(np.asarray(x_torch)).astype(np.uint8)
    return from_engine_layout(model.forward(x), dense_out)


class EngineNavir:
    """The recognizer run on the Akida engine (software backend), called like :class:`IntegerNavir`.

    ``frames`` (F, 1, H, W) uint8, ``frame_index`` (N, W), ``spec`` (N, 1, n_mels, A)
    uint8 -> (N, V) float logits: each part's engine model, the window gather and
    the concatenation on the host, and the logits layer's scale and bias applied
    to the engine's integer potentials.
    """

    def __init__(self, parts: AkidaParts):
        self.parts = parts
        for model in parts.models.values():
            model.map(None)
        logits = parts.layers["head"][-1]
        if logits.a_bits:
            raise EngineExportError(f"layer {logits.name!r}: the head must end in a logits layer")
        self._scale, self._bias = logits.out_scale, logits.out_bias

    def _run(self, part: str, x: np.ndarray) -> np.ndarray:
        return _engine_forward(self.parts.models[part], x, self.parts.layers[part][-1].kind == "dense")

    def run_part(self, part: str, x: np.ndarray) -> np.ndarray:
        """One part on the engine, in the layouts of :func:`~navir_avsr.model.nn.integer.run_parts`;
        ``head`` gives float logits (its potentials scaled on the host)."""
        if part not in self.parts.models:
            raise ValueError(f"no part {part!r} in this {self.parts.modality!r} model")
        out = self._run(part, x)
        return out.astype(np.float64) * self._scale + self._bias if part == "head" else out

    def __call__(self, frames: np.ndarray | None = None, frame_index: np.ndarray | None = None,
                 spec: np.ndarray | None = None) -> np.ndarray:
        return run_parts(self.run_part, self.parts.models, self.parts.modality, frames, frame_index, spec)


@dataclass
class LayerAgreement:
    """navir's integer outputs against the engine's, counted per layer.

    Attributes:
        counts: layer name -> [differing outputs, outputs compared].  Each layer
            is run by both on the *same* input, navir's output of the layer before,
            so a difference is that layer's own; logits layers compare the engine's
            potentials with navir's accumulators.
    """

    counts: dict[str, list[int]] = field(default_factory=dict)

    def add(self, name: str, ours: np.ndarray, theirs: np.ndarray) -> None:
        if ours.shape != theirs.shape:
            raise AssertionError(f"{name}: navir gives {ours.shape}, the engine {theirs.shape}")
        c = self.counts.setdefault(name, [0, 0])
        c[0] += int(np.count_nonzero(ours != theirs))
        c[1] += ours.size

    @property
    def differing(self) -> int:
        return sum(d for d, _ in self.counts.values())

    @property
    def compared(self) -> int:
        return sum(n for _, n in self.counts.values())

    def to_dict(self) -> dict:
        return {"differing": self.differing, "compared": self.compared,
                "layers": {k: {"differing": d, "compared": n} for k, (d, n) in self.counts.items()}}


def single_layer_models(parts: AkidaParts) -> dict[str, object]:
    """One engine model per navir layer, reading that layer's input (for :func:`compare_layers`)."""
    akida = require_akida()
    out = {}
    for part, chain in parts.layers.items():
        shape, bits = parts.inputs[part]
        for i, layer in enumerate(chain):
            first = i == 0 and part in ("image", "spec")
            model = _model(akida, [layer], shape, bits, first)
            model.map(None)
            out[layer.name] = model
            shape, bits = _shape_after(layer, shape), layer.a_bits
    return out


def compare_layers(parts: AkidaParts, frames: np.ndarray | None, frame_index: np.ndarray | None,
                   spec: np.ndarray | None, agreement: LayerAgreement | None = None,
                   single: Mapping[str, object] | None = None) -> LayerAgreement:
    """Every layer on navir's integer path and on the engine, on one batch; counts added to ``agreement``.

    Inputs as :class:`EngineNavir` takes them.  ``single``: the models of
    :func:`single_layer_models`, built here if None (pass them in for many batches).
    """
    agreement = agreement if agreement is not None else LayerAgreement()
    single = single if single is not None else single_layer_models(parts)

    def chain(part: str, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x)
        for layer in parts.layers[part]:
            theirs = np.rint(_engine_forward(single[layer.name], x, layer.kind == "dense")).astype(np.int64)
            y = run_layer(layer, x)
            ours = y if layer.a_bits else accumulate(layer, x)[0]  # a logits layer: its accumulators
            agreement.add(layer.name, ours.astype(np.int64), theirs)
            x = y
        return x

    run_parts(chain, parts.layers, parts.modality, frames, frame_index, spec)
    return agreement


# --- mapping -------------------------------------------------------------------------------

@dataclass
class PartMapping:
    """How one part maps onto a virtual AKD1000.

    Attributes:
        nps: neural processors the ``Minimal`` mapping uses.
        nps_all: NPs the default mapping (``AllNps``, spread for throughput) uses.
        device_nps: NPs the virtual device's mesh has (its HRC, the input-layer unit, apart).
        sequences: (backend, layer names) of each sequence of the minimal mapping.
        hw_only: whether ``hw_only=True`` maps the part, every sequence on the hardware (several are fine).
        hw_only_error: the mapper's message when it does not.
        layers: per layer of the minimal mapping, (name, engine layer type, NP types used, NP count).
    """

    part: str
    nps: int
    nps_all: int
    device_nps: int
    sequences: list[tuple[str, list[str]]]
    hw_only: bool
    hw_only_error: str | None
    layers: list[tuple[str, str, list[str], int]]

    def to_dict(self) -> dict:
        return {"part": self.part, "nps": self.nps, "nps_all": self.nps_all, "device_nps": self.device_nps,
                "sequences": [{"backend": b, "layers": n} for b, n in self.sequences], "hw_only": self.hw_only,
                "hw_only_error": self.hw_only_error,
                "layers": [{"name": n, "type": t, "np_types": ty, "nps": c} for n, t, ty, c in self.layers]}


def _short(enum_value) -> str:
    return str(enum_value).split(".")[-1]


def _describe(model) -> tuple[int, list[tuple[str, list[str]]], list[tuple[str, str, list[str], int]]]:
    seqs, rows, used = [], [], set()
    for seq in model.sequences:
        names = []
        for p in seq.passes:
            for layer in p.layers:
                names.append(layer.name)
                nps = list(layer.mapping.nps) if layer.mapping is not None else []
                rows.append((layer.name, _short(layer.parameters.layer_type), sorted({_short(n.type) for n in nps}),
                             len(nps)))
                used.update((n.ident.col, n.ident.row, n.ident.id) for n in nps if _short(n.type) != "HRC")
        seqs.append((_short(seq.backend), names))
    return len(used), seqs, rows


def map_part(model, part: str = "") -> PartMapping:
    """Map an engine model onto a virtual AKD1000: minimal, default, and ``hw_only=True``.

    The model is left on the software backend (``map(None)``), so it can still run.
    """
    akida = require_akida()
    device = akida.AKD1000()
    device_nps = sum(1 for n in device.mesh.nps if "HRC" not in {_short(t) for t in n.types})
    try:
        try:
            model.map(device, hw_only=True)
            # several hardware sequences are fine (the chip runs them one after another); software is not
            hw_only, err = all(_short(q.backend) == "Hardware" for q in model.sequences), None
        except RuntimeError as exc:
            hw_only, err = False, str(exc)
        model.map(device)
        nps_all, _, _ = _describe(model)
        model.map(device, mode=akida.MapMode.Minimal)
        nps, seqs, rows = _describe(model)
    finally:
        model.map(None)
    return PartMapping(part, nps, nps_all, device_nps, seqs, hw_only, err, rows)


def mapping_table(mappings: list[PartMapping]) -> str:
    """Markdown: one row per part, a total, then every layer's engine type and NPs."""
    if not mappings:
        return "(no parts)"
    device = mappings[0].device_nps
    rows = ["| part | layers | NPs (minimal) | NPs (default, spread) | sequences | on the hardware (hw_only) |",
            "|---|---|---|---|---|---|"]
    for m in mappings:
        seqs = ", ".join(f"{b} ({len(n)})" for b, n in m.sequences)
        hw = "yes" if m.hw_only else f"no: {m.hw_only_error}"
        rows.append(f"| {m.part} | {len(m.layers)} | {m.nps} of {device} | {m.nps_all} | {seqs} | {hw} |")
    total = sum(m.nps for m in mappings)
    rows.append(f"| all parts | {sum(len(m.layers) for m in mappings)} | {total} of {device} | | | |")
    rows += ["", "| layer | engine layer | NP type | NPs |", "|---|---|---|---|"]
    for m in mappings:
        for name, kind, types, n in m.layers:
            rows.append(f"| {name} | {kind} | {', '.join(types) or '-'} | {n} |")
    return "\n".join(rows)
