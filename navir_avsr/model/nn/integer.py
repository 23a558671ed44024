"""Integer inference in numpy: the Akida arithmetic of docs/reference.md section 4, layer by layer.

Every layer takes integer inputs (uint8 for an input layer, 4-bit
activations otherwise) and integer weights, forms the integer accumulator
``acc = sum(w * x)`` and fires ``clip(ceil((acc - threshold) / act_step), 0,
2**a_bits - 1)`` with the threshold and step the engine holds
(:func:`engine_params`: an integer threshold, a step on a grid of 1/16),
in integer arithmetic; the last layer of the head outputs ``acc*scale + bias``
(the logits).

Accumulators are computed in floating point over integer-valued arrays, which
is exact, and so the same on every CPU whatever order a kernel sums in: every
partial sum of integers is an integer no larger than the layer's bound
``max|x| * max_o sum|w_o|``, and a float format holds every integer below
2**24 (float32) or 2**53 (float64) exactly.  Convolutions run as torch's
``conv2d`` (oneDNN's direct convolution) in float32 where a layer's bound is
under 2**24 (every layer of the shipped models: at most ~1.7e6) and in float64
otherwise; dense layers are float64 matrix products.  ``_exact`` checks the
bound.  The activation ``ceil((acc - threshold) * 16 / step_units)`` is then
formed in float64: the numerator is an exact integer, and for a quotient that
is not an integer, ``n / d`` lies at least ``1/d`` (``d < 2**40``) away from
the next integer, far more than float64's rounding error below the largest
activation (16), so the ceiling, and so the clipped activation, is the exact
one; :func:`run_layer` keeps the int64 form for reference and a test compares
the two.  A separable layer is one Akida layer with one activation: its
depthwise sums stay integer and unquantized on the way into the pointwise sum.

:class:`IntegerNavir` wires the exported layers like
:class:`navir_avsr.model.nn.NavirAVSR`: the image encoder once per frame, window
gather, temporal video encoder, spectrogram encoder, concatenation, head.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Collection

import numpy as np
import torch

from .quant import IntLayer, export_blocks, is_quantized

__all__ = ["run_layer", "run_layers", "run_parts", "IntegerNavir", "accumulate", "activate", "engine_params",
           "ACT_STEP_FRACTION_BITS", "PARTS"]

_EXACT_LIMIT = 2.0**52
#: Below this accumulator bound a convolution runs in float32, exactly (2**24: float32's exact integers).
_FLOAT32_LIMIT = 2.0**24

#: The Akida engine keeps ``act_step`` in fixed point with this many fractional
#: bits, rounding a finer value down (docs/reference.md section 4).
ACT_STEP_FRACTION_BITS = 4

#: The recognizer's parts in data-flow order (each a chain of layers).
PARTS: tuple[str, ...] = ("image", "video", "spec", "head")
#: The parts that read a raw uint8 stream, and what it is called in errors.
_RAW_INPUTS = {"image": "frames", "spec": "spec"}


def _same_pads(shape: tuple[int, ...], k: int, s: int) -> list[int]:
    """``torch.nn.functional.pad``'s list (last axis first) for a 'same' convolution (the odd pixel after)."""
    pads: list[int] = []
    for n in reversed(shape[2:]):
        total = max((math.ceil(n / s) - 1) * s + k - n, 0)
        pads += [total // 2, total - total // 2]
    return pads


def _conv(x: np.ndarray, w: np.ndarray, k: int, s: int, groups: int, bound: float) -> np.ndarray:
    """The exact integer 'same' convolution of integer-valued ``x`` by integer ``w``, as float64."""
    import torch.nn.functional as F

    dtype = torch.float32 if bound < _FLOAT32_LIMIT else torch.float64
    xt = torch.from_numpy(np.ascontiguousarray(x)).to(dtype)
    if k > 1:
        xt = F.pad(xt, _same_pads(x.shape, k, s))
    with torch.no_grad():
        acc = F.conv2d(xt.contiguous(memory_format=torch.channels_last), torch.from_numpy(w).to(dtype), stride=s,
                       groups=groups)
    return acc.to(torch.float64).contiguous().numpy()


def _exact(acc_bound: float, name: str) -> None:
    if acc_bound >= _EXACT_LIMIT:
        raise OverflowError(f"{name}: accumulator bound {acc_bound:.3g} exceeds exact float64 range")


def accumulate(layer: IntLayer, x: np.ndarray) -> tuple[np.ndarray, int]:
    """Integer accumulator of ``layer`` on integer input ``x``, and the pool size (H*W, 1 if none).

    Conv input (N, C, H, W) -> (N, O, Ho, Wo); dense input (N, I) or, with
    ``pool``, (N, C, H, W) summed over H, W -> (N, O).
    """
    xmax = float(np.abs(x).max()) if x.size else 0.0
    if layer.kind == "conv":
        (w,) = layer.weights
        bound = xmax * np.abs(w).sum(axis=(1, 2, 3)).max()
        _exact(bound, layer.name)
        return _conv(x, w, layer.kernel, layer.stride, 1, bound), 1
    if layer.kind == "separable":
        dw, pw = layer.weights
        d_bound = xmax * np.abs(dw).sum(axis=(1, 2, 3)).max()
        bound = d_bound * np.abs(pw).sum(axis=(1, 2, 3)).max()
        _exact(bound, layer.name)
        dacc = _conv(x, dw, layer.kernel, layer.stride, dw.shape[0], d_bound)
        return _conv(dacc, pw, 1, 1, 1, bound), 1
    if layer.kind == "dense":
        xf = x.astype(np.float64, copy=False)
        (w,) = layer.weights
        hw = 1
        if layer.pool:
            hw = xf.shape[2] * xf.shape[3]
            xf = xf.sum(axis=(2, 3))  # Akida's average pool: a spatial sum
        _exact(xmax * hw * np.abs(w).sum(axis=1).max(), layer.name)
        return xf @ w.astype(np.float64).T, hw
    raise ValueError(f"unknown layer kind {layer.kind!r}")


def engine_params(layer: IntLayer, pool: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The ``threshold`` and ``act_step`` the chip holds for ``layer`` after a sum pool of ``pool`` positions.

    Returns ``(threshold, step_units)``: int64 arrays per output channel, the
    threshold an integer and the step ``step_units / 2**ACT_STEP_FRACTION_BITS``.
    The engine takes an int32 threshold and rounds ``act_step`` down to that grid;
    here the exported float threshold is rounded down, which keeps exactly which
    accumulators fire (``acc > t`` and ``acc > floor(t)`` agree on integers), and
    the step is rounded to the nearest grid point (at least one).
    """
    if layer.threshold is None or layer.act_step is None:
        raise ValueError(f"{layer.name}: a layer without an activation has no threshold")
    unit = 2**ACT_STEP_FRACTION_BITS
    threshold = np.floor(np.asarray(layer.threshold, np.float64) * pool).astype(np.int64)
    step_units = np.maximum(np.rint(np.asarray(layer.act_step, np.float64) * pool * unit), 1).astype(np.int64)
    return threshold, step_units


def activate(acc: np.ndarray, threshold: np.ndarray, step_units: np.ndarray, a_bits: int,
             exact_int: bool = False) -> np.ndarray:
    """``clip(ceil((acc - threshold) / (step_units / 16)), 0, 2**a_bits - 1)`` as int16, per output channel.

    ``acc``: integer-valued accumulators (N, O[, H, W]); ``threshold``, ``step_units``: (O,) int64
    (:func:`engine_params`). Computed in float64, which gives the exact result (module docstring);
    ``exact_int`` computes it in int64 instead, the reference the float64 form is tested against.
    """
    shape = (1, -1) + (1,) * (acc.ndim - 2)
    top = 2**a_bits - 1
    if exact_int:
        num = (acc.astype(np.int64) - threshold.reshape(shape)) << ACT_STEP_FRACTION_BITS
        y = -((-num) // step_units.reshape(shape))  # ceil division, exact on integers
        return np.clip(y, 0, top).astype(np.int16)
    y = acc - threshold.reshape(shape).astype(np.float64)
    y *= 2.0**ACT_STEP_FRACTION_BITS
    y /= step_units.reshape(shape).astype(np.float64)
    np.ceil(y, out=y)
    np.clip(y, 0, top, out=y)
    return y.astype(np.int16)


def run_layer(layer: IntLayer, x: np.ndarray) -> np.ndarray:
    """One layer: int activations (int16) or, for the logits layer, float64 logits.

    Activations are ``ceil((acc - threshold) / act_step)`` clipped to ``[0, 2**a_bits - 1]``
    with the engine's parameters (:func:`engine_params`), exactly (:func:`activate`).
    """
    acc, hw = accumulate(layer, x)
    if layer.a_bits == 0:
        shape = (1, -1) + (1,) * (acc.ndim - 2)
        return acc * layer.out_scale.reshape(shape) + layer.out_bias.reshape(shape)
    return activate(acc, *engine_params(layer, hw), layer.a_bits)


def run_layers(layers: list[IntLayer], x: np.ndarray, rates: dict[str, list[int]] | None = None) -> np.ndarray:
    """Run a chain of layers; optionally count non-zero outputs per layer into ``rates``."""
    for layer in layers:
        x = run_layer(layer, x)
        if rates is not None and layer.a_bits:
            c = rates.setdefault(layer.name, [0, 0])
            c[0] += int(np.count_nonzero(x))
            c[1] += x.size
    return x


def run_parts(run: Callable[[str, np.ndarray], np.ndarray], present: Collection[str], modality: str,
              frames: np.ndarray | None, frame_index: np.ndarray | None, spec: np.ndarray | None) -> np.ndarray:
    """The recognizer's flow over its parts, each computed by ``run(part, x)`` (torch layout in and out).

    ``image`` runs once per frame and each window gathers its frames' embeddings
    for ``video``; ``spec`` runs per window; the embeddings are concatenated for
    ``head``, whose output is returned.  ``present``: the parts the model has.

    Raises:
        ValueError: a stream the model reads is missing.
    """
    embeddings = []
    if "image" in present:
        if frames is None or frame_index is None:
            raise ValueError(f"a {modality!r} model needs frames and frame_index")
        emb = run("image", frames)  # (F, D)
        embeddings.append(run("video", emb[np.asarray(frame_index)].transpose(0, 2, 1)[..., None]))
    if "spec" in present:
        if spec is None:
            raise ValueError(f"a {modality!r} model needs spectrogram windows")
        embeddings.append(run("spec", spec))
    x = embeddings[0] if len(embeddings) == 1 else np.concatenate(embeddings, axis=1)
    return run("head", x)


class IntegerNavir:
    """Integer-only inference of a QAT :class:`navir_avsr.model.nn.NavirAVSR`.

    Build with :meth:`from_model`; call like the torch model, with numpy
    arrays: ``frames`` (F, 1, H, W) uint8, ``frame_index`` (N, W) int,
    ``spec`` (N, 1, n_mels, A) uint8.  Returns (N, V) float logits.
    """

    def __init__(self, image: list[IntLayer] | None, video: list[IntLayer] | None, spec: list[IntLayer] | None,
                 head: list[IntLayer], modality: str):
        self.image, self.video, self.spec, self.head = image, video, spec, head
        self.modality = modality
        self.rates: dict[str, list[int]] = {}

    @classmethod
    def from_model(cls, model: torch.nn.Module) -> IntegerNavir:
        if not is_quantized(model):
            raise ValueError("export needs a quantized model (navir_avsr.model.nn.quant.prepare_qat)")

        def prefixed(layers, prefix):
            for layer in layers:
                layer.name = f"{prefix}.{layer.name}"
            return layers

        image = video = spec = None
        head_in = []
        if model.image_encoder is not None:
            image = prefixed(export_blocks(model.image_encoder, 1 / 255), "image_encoder")
            video = prefixed(export_blocks(model.video_encoder, image[-1].out_unit), "video_encoder")
            head_in.append(video[-1].out_unit)
        if model.spec_encoder is not None:
            spec = prefixed(export_blocks(model.spec_encoder, 1 / 255), "spec_encoder")
            head_in.append(spec[-1].out_unit)
        if len(set(head_in)) != 1:
            # One input scale per layer on the chip: the concatenated embeddings must share it.
            raise ValueError(f"head inputs have different activation steps {head_in}")
        head = prefixed(export_blocks(model.head, head_in[0]), "head")
        return cls(image, video, spec, head, model.modality)

    def layers(self) -> list[IntLayer]:
        return [layer for part in (self.image, self.video, self.spec, self.head) if part for layer in part]

    def run_part(self, part: str, x: np.ndarray, record: bool = False) -> np.ndarray:
        """One part (:data:`PARTS`) on its input, in the layouts of :func:`run_parts`; ``head`` gives logits."""
        layers = getattr(self, part, None) if part in PARTS else None
        if not layers:
            raise ValueError(f"no part {part!r} in this {self.modality!r} model")
        if part in _RAW_INPUTS:
            x = _as_uint8(x, _RAW_INPUTS[part])
        return run_layers(layers, x, self.rates if record else None)

    def __call__(self, frames: np.ndarray | None = None, frame_index: np.ndarray | None = None,
                 spec: np.ndarray | None = None, record: bool = False) -> np.ndarray:
        return run_parts(lambda part, x: self.run_part(part, x, record), [p for p in PARTS if getattr(self, p)],
                         self.modality, frames, frame_index, spec)

    _FORMAT = "navir-integer-v1"

    def save(self, path: str | os.PathLike) -> None:
        """Write an ``.npz`` of plain arrays plus a JSON header (loadable without pickle)."""
        arrays: dict[str, np.ndarray] = {}
        meta = {"format": self._FORMAT, "modality": self.modality, "parts": {}}
        for part in PARTS:
            layers = getattr(self, part)
            if layers is None:
                continue
            meta["parts"][part] = []
            for i, layer in enumerate(layers):
                key = f"{part}.{i}"
                for j, w in enumerate(layer.weights):
                    arrays[f"{key}.w{j}"] = w
                for field_ in ("threshold", "act_step", "out_scale", "out_bias"):
                    v = getattr(layer, field_)
                    if v is not None:
                        arrays[f"{key}.{field_}"] = np.asarray(v, np.float64)
                meta["parts"][part].append({
                    "name": layer.name, "kind": layer.kind, "n_weights": len(layer.weights), "stride": layer.stride,
                    "kernel": layer.kernel, "pool": layer.pool, "a_bits": layer.a_bits, "in_scale": layer.in_scale,
                    "out_unit": layer.out_unit, "w_bits": layer.w_bits, "is_input_layer": layer.is_input_layer})
        arrays["__meta__"] = np.array(json.dumps(meta))
        np.savez(path, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> IntegerNavir:
        """Read a file written by :meth:`save`.

        Raises:
            ValueError: not such a file (no header, another format, missing arrays).
        """
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError) as e:
            raise ValueError(f"{path}: not a readable integer-model file ({e})") from None
        try:
            meta = json.loads(str(data.pop("__meta__")))
            if meta.get("format") != cls._FORMAT:
                raise ValueError(f"format {meta.get('format')!r}")
            parts: dict[str, list[IntLayer] | None] = {p: None for p in PARTS}
            for part, specs in meta["parts"].items():
                layers = []
                for i, spec in enumerate(specs):
                    key = f"{part}.{i}"
                    n = spec.pop("n_weights")
                    extra = {f: data[f"{key}.{f}"] for f in ("threshold", "act_step", "out_scale", "out_bias")
                             if f"{key}.{f}" in data}
                    layers.append(IntLayer(weights=tuple(data[f"{key}.w{j}"] for j in range(n)), **spec, **extra))
                parts[part] = layers
            return cls(parts["image"], parts["video"], parts["spec"], parts["head"], meta["modality"])
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as e:
            raise ValueError(f"{path}: not a NAVIR integer model ({e})") from None

    def firing_rates(self) -> dict[str, float]:
        """Per-layer fraction of non-zero activations over the calls made with ``record=True``."""
        out = {k: nz / max(n, 1) for k, (nz, n) in self.rates.items()}
        total = sum(n for _, n in self.rates.values())
        out["mean"] = sum(nz for nz, _ in self.rates.values()) / max(total, 1)
        return out


def _as_uint8(x, what: str) -> np.ndarray:
    a = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    if a.dtype != np.uint8:
        if a.size and (a.min() < 0 or a.max() > 255 or not np.all(a == np.rint(a))):
            raise ValueError(f"{what}: the input layer takes uint8 values")
        a = a.astype(np.uint8)
    return a
