"""Quantization-aware training (QAT) in the Akida style, export to integers, firing rates.

Scheme (docs/reference.md section 4, paper Section III-H): triples ``w_in/w/a``;
``hybrid`` gives the image and spectrogram encoders 8/4/4 (8-bit weights only
on their input layer, which reads uint8) and the temporal video encoder and
the head 4/4/4.  8-bit integer weights lie in [-127, 127], 4-bit in [-7, 7];
activations are 4-bit, [0, 15].

:func:`prepare_qat` calibrates the activation ranges of the ReLU blocks on a
few float batches, then switches every block to fake quantization (BN folded
with frozen statistics, straight-through gradients; see ``layers.py``).
:func:`export` turns the QAT model into integer layers for
:mod:`navir_avsr.model.nn.integer`: integer weights, and per output channel a
``threshold`` and ``act_step`` such that each layer computes
``clip(ceil((acc - threshold) / act_step), 0, 2**a_bits - 1)``.

Derivation, for a block with input scale ``s_in`` (1/255 for uint8 input, the
previous block's step otherwise), weight scale ``s_w`` (per output channel;
``s_dw * s_pw`` for separable), folded bias ``b`` and activation step ``s_a``:
the real pre-activation is ``z = s_w*s_in*acc + b`` and fake quantization
outputs ``ceil(z/s_a - 1/2)``, so ``act_step = s_a/(s_w*s_in)`` and
``threshold = -b/(s_w*s_in) + act_step/2``.  A global average pool before a
dense layer is a spatial sum on the chip; its 1/(H*W) multiplies both.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from .layers import AkidaBlock, AkidaConv, AkidaDense, AkidaSeparable, QuantConfig, weight_scale

__all__ = [
    "SCHEMES",
    "IntLayer",
    "prepare_qat",
    "calibrate",
    "set_quantized",
    "is_quantized",
    "module_scheme",
    "export_blocks",
    "firing_rates",
    "ActivityMeter",
    "qat_blocks",
    "range_parameters",
    "threshold_parameters",
    "RANGE_FLOOR",
]

# Smallest activation range a learned one may shrink to (a range of 0 has no step).
RANGE_FLOOR = 1e-3

# (w_in, w, a) per top-level module of NavirAVSR.
SCHEMES: Mapping[str, Mapping[str, tuple[int, int, int]]] = {
    "hybrid": {"image_encoder": (8, 4, 4), "spec_encoder": (8, 4, 4), "video_encoder": (4, 4, 4), "head": (4, 4, 4)},
    # The standard AkidaNet triple everywhere: refused by the checker, because the
    # video encoder and the head read 4-bit activations, not a uint8 input.
    "8/4/4": {"image_encoder": (8, 4, 4), "spec_encoder": (8, 4, 4), "video_encoder": (8, 4, 4), "head": (8, 4, 4)},
}


def qat_blocks(module: nn.Module) -> Iterator[tuple[str, AkidaBlock]]:
    """Every :class:`AkidaBlock` under ``module``, in forward order, with its qualified name."""
    for name, m in module.named_modules():
        if isinstance(m, AkidaBlock):
            yield name, m


def range_parameters(model: nn.Module) -> list[nn.Parameter]:
    """The activation ranges (``act_max``) QAT may learn: those of the ReLU blocks.

    The ReLU6 ranges stay at 6 (concatenated embeddings share that scale) and
    the logits layer has none.  Learning a range changes nothing in the
    integer arithmetic: each layer still has one step, exported as its
    ``act_step`` and ``threshold``.  After each optimizer step a caller keeps
    them at or above :data:`RANGE_FLOOR`.
    """
    return [b.act_max for _, b in qat_blocks(model) if b.act == "relu"]


def threshold_parameters(model: nn.Module) -> list[nn.Parameter]:
    """The biases of the blocks with an activation (BN shifts, or the layer bias without BN).

    On the chip each folds into its channel's ``threshold``; the logits layer's bias
    (no activation) is not one.
    """
    out = []
    for _, b in qat_blocks(model):
        if b.act == "none":
            continue
        out += [p for n, p in b.named_parameters() if n.endswith("bias") and p.requires_grad]
    return out


def module_scheme(model: nn.Module, scheme: str | Mapping[str, tuple[int, int, int]] = "hybrid"):
    """(top-level module name, (w_in, w, a)) for each quantized part of ``model``."""
    table = SCHEMES[scheme] if isinstance(scheme, str) else scheme
    out = []
    for name, child in model.named_children():
        if child is None or not any(True for _ in qat_blocks(child)):
            continue
        if name not in table:
            raise ValueError(f"quantization scheme has no entry for module {name!r}")
        out.append((name, table[name]))
    return out


@torch.no_grad()
def calibrate(model: nn.Module, batches: Iterable[Mapping[str, torch.Tensor] | tuple]) -> None:
    """Set ``act_max`` of every ReLU block to the largest 99.9th percentile of its input seen on ``batches``.

    ``batches`` yields keyword dicts or positional tuples for ``model(...)``.
    """
    blocks = [b for _, b in qat_blocks(model) if b.act == "relu"]
    was_training = model.training
    model.eval()
    for b in blocks:
        b.act_max.zero_()
        b.calibrating = True
    try:
        n = 0
        for batch in batches:
            model(**batch) if isinstance(batch, Mapping) else model(*batch)
            n += 1
        if n == 0:
            raise ValueError("calibration needs at least one batch")
    finally:
        for b in blocks:
            b.calibrating = False
            if float(b.act_max) <= 0:  # never fired on the calibration data
                b.act_max.fill_(1.0)
    model.train(was_training)


def set_quantized(model: nn.Module, scheme: str | Mapping[str, tuple[int, int, int]] | None = "hybrid") -> None:
    """Switch every block to fake quantization under ``scheme`` (``None``: back to float)."""
    if scheme is None:
        for _, b in qat_blocks(model):
            b.qconfig = None
        return
    for name, (w_in, w, a) in module_scheme(model, scheme):
        # w_in is the paper's "first layer" width, applied to each module's first block;
        # the checker then refuses 8 bits where that block is not the chip's input layer.
        for i, (_, b) in enumerate(qat_blocks(getattr(model, name))):
            b.qconfig = QuantConfig(w_in if i == 0 else w, a)


def is_quantized(model: nn.Module) -> bool:
    return any(b.quantized for _, b in qat_blocks(model))


def prepare_qat(model: nn.Module, calib_batches: Iterable, scheme: str = "hybrid") -> nn.Module:
    """Calibrate activation ranges in float, then turn on fake quantization (in place)."""
    set_quantized(model, None)
    calibrate(model, calib_batches)
    set_quantized(model, scheme)
    return model


# --- export -------------------------------------------------------------------------

@dataclass
class IntLayer:
    """One exported Akida layer.

    Attributes:
        name: the block's qualified name in the torch model.
        kind: ``conv``, ``separable`` or ``dense``.
        weights: integer arrays (int8): ``(w,)`` for conv (O, C, k, k) and dense
            (O, I); ``(dw, pw)`` for separable, dw (C, 1, k, k), pw (O, C, 1, 1).
            Torch orientation (cross-correlation); the chip's convolution is
            a true one, so a real Akida export would flip the kernels.
        stride, kernel: for convolutions ('same' padding, TF style).
        pool: dense layer preceded by a global sum pool over H, W.
        threshold, act_step: per output channel (float64), for a 1x1 pool
            window; a pool over H*W multiplies both by H*W.
        a_bits: activation bits, or 0 for the logits layer.
        out_scale, out_bias: logits layer only: ``logits = acc*out_scale + out_bias``.
        in_scale: real value of one input unit (for reference and tests).
        out_unit: real value of one output unit (``s_a``), 0 for logits.
        w_bits, is_input_layer: as quantized.
    """

    name: str
    kind: str
    weights: tuple[np.ndarray, ...]
    stride: int = 1
    kernel: int = 1
    pool: bool = False
    threshold: np.ndarray | None = None
    act_step: np.ndarray | None = None
    a_bits: int = 4
    out_scale: np.ndarray | None = None
    out_bias: np.ndarray | None = None
    in_scale: float = 1.0
    out_unit: float = 0.0
    w_bits: int = 4
    is_input_layer: bool = False
    meta: dict = field(default_factory=dict)


def _int_weights(w: torch.Tensor, bits: int, per_channel: bool) -> tuple[np.ndarray, np.ndarray]:
    s = weight_scale(w, bits, per_channel)
    q = torch.round(w / s)
    qmax = 2 ** (bits - 1) - 1
    if float(q.abs().max()) > qmax:  # cannot happen with a max-based scale; guard the invariant
        raise AssertionError(f"weights out of the {bits}-bit range")
    return q.detach().cpu().numpy().astype(np.int8), s.detach().cpu().double().numpy().reshape(-1)


@torch.no_grad()
def _export_block(name: str, b: AkidaBlock, in_scale: float) -> IntLayer:
    if b.qconfig is None:
        raise ValueError(f"layer {name!r} is not quantized; run prepare_qat first")
    bits = b.qconfig.w_bits
    weights, b_f = b.folded()
    if isinstance(b, AkidaConv):
        w_int, s_w = _int_weights(weights[0], bits, True)
        layer = IntLayer(name, "conv", (w_int,), b.stride, b.kernel)
    elif isinstance(b, AkidaSeparable):
        dw_int, s_dw = _int_weights(weights[0], bits, False)
        pw_int, s_pw = _int_weights(weights[1], bits, True)
        s_w = s_dw[0] * s_pw
        layer = IntLayer(name, "separable", (dw_int, pw_int), b.stride, b.kernel)
    elif isinstance(b, AkidaDense):
        w_int, s_w = _int_weights(weights[0], bits, True)
        layer = IntLayer(name, "dense", (w_int,), pool=b.pool)
    else:
        raise TypeError(f"cannot export {type(b).__name__} ({name})")
    bias = b_f.detach().cpu().double().numpy()
    unit = s_w * in_scale  # real value of one accumulator unit, per output channel
    layer.in_scale, layer.w_bits, layer.is_input_layer = in_scale, bits, b.is_input_layer
    if b.act == "none":
        layer.a_bits, layer.out_scale, layer.out_bias = 0, unit, bias
    else:
        s_a = b.act_max.item() / (2**b.qconfig.a_bits - 1)
        step = s_a / unit
        layer.a_bits, layer.act_step, layer.threshold = b.qconfig.a_bits, step, -bias / unit + 0.5 * step
        layer.out_unit = s_a
    return layer


def export_blocks(module: nn.Module, in_scale: float) -> list[IntLayer]:
    """Integer layers of a quantized sequential module (an encoder or the head).

    Args:
        in_scale: real value of one input unit (1/255 for uint8 input).
    """
    layers = []
    scale = in_scale
    for name, b in qat_blocks(module):
        layer = _export_block(name, b, scale)
        layers.append(layer)
        scale = layer.out_unit
    return layers


# --- firing rates ----------------------------------------------------------------------

@torch.no_grad()
def firing_rates(model: nn.Module, batches: Iterable[Mapping[str, torch.Tensor] | tuple]) -> dict[str, float]:
    """Fraction of non-zero quantized activations per block (blocks with an activation).

    Run on real inputs; ``"mean"`` is the average over all activations of all
    layers (weighted by count), the figure the paper's energy model uses.
    """
    if not is_quantized(model):
        raise ValueError("firing rates are defined on quantized activations; run prepare_qat first")
    counts: dict[str, list[int]] = {}
    hooks = []
    for name, b in qat_blocks(model):
        if b.act == "none":
            continue

        def hook(_m, _inp, out, name=name):
            c = counts.setdefault(name, [0, 0])
            c[0] += int((out != 0).sum())
            c[1] += out.numel()

        hooks.append(b.register_forward_hook(hook))
    was_training = model.training
    model.eval()
    try:
        for batch in batches:
            model(**batch) if isinstance(batch, Mapping) else model(*batch)
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    rates = {k: nz / max(n, 1) for k, (nz, n) in counts.items()}
    total = sum(n for _, n in counts.values())
    rates["mean"] = sum(nz for nz, _ in counts.values()) / max(total, 1)
    return rates


class ActivityMeter:
    """The firing rate of a quantized model's activations, differentiable, for a sparsity penalty.

    While active (a context manager), every quantized block with an activation
    adds its output to running sums over the forward passes since the last
    :meth:`reset`.  :meth:`penalty` is the firing rate itself, written as
    ``mean(min(a / step, 1))`` over every activation of every layer (count
    weighted, like the ``mean`` of :func:`firing_rates`): an activation is 0 or
    a whole number of steps, so its value is exactly "fires or not".  Its
    gradient reaches the pre-activation only through the quantizer's
    straight-through estimate at levels 0 and 1, so it pushes down activations
    near the firing threshold and leaves strong ones, which carry the signal,
    alone.  :meth:`rate` is the same figure as a float, without the graph.

    The step is detached, so the penalty does not move learned ranges directly.
    """

    def __init__(self, model: nn.Module):
        if not is_quantized(model):
            raise ValueError("a sparsity penalty acts on quantized activations; quantize the model first (QAT)")
        self.blocks = [(n, b) for n, b in qat_blocks(model) if b.act != "none"]
        self._hooks: list = []
        self.reset()

    def reset(self) -> None:
        self._fired = None
        self._nonzero = 0
        self._count = 0

    def _hook(self, block, _inp, out) -> None:
        step = block.act_max.detach() / (2**block.qconfig.a_bits - 1)
        fired = (out / step).clamp(max=1.0).sum()
        self._fired = fired if self._fired is None else self._fired + fired
        self._nonzero += int(torch.count_nonzero(out.detach()))
        self._count += out.numel()

    def __enter__(self) -> ActivityMeter:
        self._hooks = [b.register_forward_hook(self._hook) for _, b in self.blocks]
        return self

    def __exit__(self, *exc) -> None:
        for h in self._hooks:
            h.remove()
        self._hooks = []

    def penalty(self) -> torch.Tensor:
        """The firing rate over the activations seen since :meth:`reset`, as a tensor with a gradient (0 if none)."""
        if self._fired is None:
            return torch.zeros(())
        return self._fired / self._count

    def rate(self) -> float:
        """The same firing rate as a float."""
        return self._nonzero / max(self._count, 1)
