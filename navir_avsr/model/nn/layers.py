"""Akida-compatible building blocks with a float mode and a fake-quantized (QAT) mode.

Every block is one AKD1000 layer (docs/reference.md section 4): ``AkidaConv``
(InputConvolutional / Convolutional), ``AkidaSeparable``
(SeparableConvolutional: depthwise then pointwise, one activation) and
``AkidaDense`` (FullyConnected, optionally after a global average pool, which
Akida computes as a spatial sum).  Each block owns its torch sub-modules
(``nn.Conv2d``, ``nn.Linear``, ``nn.BatchNorm*``) so that the compatibility
checker can walk any model with plain ``named_modules()``.

Quantized mode (set by :func:`navir_avsr.model.nn.quant.prepare_qat`):

* BatchNorm is folded into the weights with its running statistics frozen, so
  the forward pass of QAT is exactly the network that gets exported;
* weights are fake-quantized symmetrically, per output channel (per tensor
  for the depthwise part, because the pointwise sum mixes depthwise channels
  and one scale must factor out of it), with round-to-nearest and a
  straight-through gradient;
* activations are fake-quantized to ``a_bits`` unsigned levels of step
  ``act_max / (2**a_bits - 1)`` as ``clip(ceil(z/step - 1/2), 0, qmax)``:
  the integer path computes ``clip(ceil((acc - threshold)/act_step), 0, qmax)``
  and the ``-1/2`` (round to nearest, ties down) is folded into its threshold.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "Activation",
    "QuantConfig",
    "AkidaBlock",
    "AkidaConv",
    "AkidaSeparable",
    "AkidaDense",
    "fake_quant_weight",
    "fake_quant_act",
    "same_pad",
]

Activation = Literal["relu", "relu6", "none"]


class QuantConfig:
    """Bit widths of one quantized block.

    Attributes:
        w_bits: weight bits (8 allowed only on an input layer).
        a_bits: activation bits of the block's output (ignored when the block
            has no activation, e.g. the logits layer).
    """

    __slots__ = ("w_bits", "a_bits")

    def __init__(self, w_bits: int, a_bits: int):
        if w_bits not in (2, 4, 8) or a_bits not in (1, 2, 4):
            raise ValueError(f"unsupported quantization w{w_bits}/a{a_bits}")
        self.w_bits = w_bits
        self.a_bits = a_bits

    def __repr__(self) -> str:
        return f"QuantConfig(w_bits={self.w_bits}, a_bits={self.a_bits})"


def same_pad(x: torch.Tensor, kernel: int, stride: int) -> torch.Tensor:
    """Pad H and W like TensorFlow/Akida 'same' (extra row/column at the bottom/right)."""
    pads = []
    for n in (x.shape[-1], x.shape[-2]):  # F.pad wants last dim first
        total = max((math.ceil(n / stride) - 1) * stride + kernel - n, 0)
        pads += [total // 2, total - total // 2]
    if not any(pads):
        return x
    return F.pad(x, pads)


class _RoundSTE(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):  # noqa: D401
        return torch.round(x)

    @staticmethod
    def backward(ctx, g):
        return g


def weight_scale(w: torch.Tensor, bits: int, per_channel: bool) -> torch.Tensor:
    """Symmetric scale so that max|w| maps to 2**(bits-1) - 1 (per output channel or per tensor)."""
    qmax = 2 ** (bits - 1) - 1
    if per_channel:
        m = w.detach().abs().flatten(1).amax(dim=1)
        m = m.view(-1, *([1] * (w.dim() - 1)))
    else:
        m = w.detach().abs().amax()
    return torch.clamp(m, min=1e-8) / qmax


def fake_quant_weight(w: torch.Tensor, bits: int, per_channel: bool = True) -> torch.Tensor:
    """``round(w/s)*s`` with a straight-through gradient; integers lie in [-(2**(b-1)-1), 2**(b-1)-1]."""
    s = weight_scale(w, bits, per_channel)
    return _RoundSTE.apply(w / s) * s


def fake_quant_act(z: torch.Tensor, act_max: torch.Tensor | float, bits: int) -> torch.Tensor:
    """Bounded ReLU quantized to ``2**bits`` levels, ``clip(ceil(z/step - 1/2), 0, qmax) * step``.

    The gradient to ``z`` is straight-through inside (0, act_max) and zero outside,
    the usual clipped-ReLU STE.  A learnable ``act_max`` gets the LSQ gradient
    (Esser et al., 2020): ``(round(q) - q) / qmax`` inside the range,
    1 above it, 0 below.
    """
    qmax = 2**bits - 1
    step = act_max / qmax
    q = torch.clamp(z / step, 0.0, float(qmax))
    return (q + (torch.ceil(q - 0.5) - q).detach()) * step


class AkidaBlock(nn.Module):
    """Common state of a block: activation, quantization config and activation range.

    Attributes:
        act: ``relu`` (AkidaNet blocks), ``relu6`` (dense projections; range
            fixed at 6 so concatenated embeddings share one scale) or ``none``
            (logits).
        is_input_layer: the block receives the raw uint8 input of its module
            (the only place 8-bit weights are allowed).
        qconfig: ``None`` in float mode.
        act_max: upper end of the quantized activation range (calibrated for
            ``relu`` blocks, 6 for ``relu6``).  A parameter that does not
            require a gradient: QAT may learn it (``requires_grad_``; the
            quantizer's straight-through form gives it the LSQ gradient,
            :func:`navir_avsr.model.nn.quant.range_parameters`).
    """

    def __init__(self, act: Activation, is_input_layer: bool = False):
        super().__init__()
        if act not in ("relu", "relu6", "none"):
            raise ValueError(f"unknown activation {act!r}")
        self.act = act
        self.is_input_layer = is_input_layer
        self.qconfig: QuantConfig | None = None
        self.act_max = nn.Parameter(torch.tensor(6.0), requires_grad=False)
        self.calibrating = False

    @property
    def quantized(self) -> bool:
        return self.qconfig is not None

    def _activate(self, z: torch.Tensor) -> torch.Tensor:
        if self.calibrating and self.act == "relu":
            # A high percentile rather than the max: one outlier would waste
            # most of the 16 levels.  quant.calibrate zeroes act_max first and
            # this keeps the largest percentile seen over the batches.
            pos = z.detach().flatten()
            pos = pos[pos > 0]
            if pos.numel():
                v = pos.kthvalue(max(1, int(0.999 * pos.numel()))).values.clamp(min=1e-3)
                self.act_max.copy_(torch.maximum(self.act_max, v))
        if self.act == "none":
            return z
        if self.qconfig is not None:
            if self._inference():  # weights pre-scaled by _forward_weights(): z is already z/step - 1/2
                return z.ceil_().clamp_(0, 2**self.qconfig.a_bits - 1).mul_(self._step())
            return fake_quant_act(z, self.act_max, self.qconfig.a_bits)
        inplace = not torch.is_grad_enabled()  # z is a fresh conv output nobody else holds
        return F.relu(z, inplace=inplace) if self.act == "relu" else F.relu6(z, inplace=inplace)

    def folded(self) -> tuple[tuple[torch.Tensor, ...], torch.Tensor]:  # pragma: no cover - abstract
        """Weights with BN folded in and the folded bias (float)."""
        raise NotImplementedError

    def _quantize(self, ws: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, ...]:
        return tuple(fake_quant_weight(w, self.qconfig.w_bits) for w in ws)

    def _forward_weights(self) -> tuple[tuple[torch.Tensor, ...], torch.Tensor]:
        """The weights the forward pass uses: BN folded, fake-quantized in QAT mode.

        At inference (eval mode, no autograd) they are cached and rebuilt only
        when a parameter or buffer changes, which takes the BN and
        weight-quantization ops out of every call.
        """
        inference = self._inference()
        if inference:
            q = self.qconfig
            # Version counters catch in-place updates (optimizer steps, load_state_dict),
            # storage addresses catch replaced tensors (.to(), assigning .data).
            key = (tuple((t._version, t.data_ptr()) for t in self.parameters()),
                   tuple((t._version, t.data_ptr()) for t in self.buffers()),
                   None if q is None else (q.w_bits, q.a_bits))
            cache = self.__dict__.get("_cache")
            if cache is not None and cache[0] == key:
                return cache[1]
        ws, b = self.folded()
        if self.qconfig is not None:
            ws = self._quantize(ws)
            if inference and self.act != "none":
                # Pre-scale by 1/step and fold the -1/2 into the bias, so that
                # _activate only needs ceil, clip and one multiply, in place.
                inv = 1.0 / self._step()
                ws = ws[:-1] + (ws[-1] * inv,)
                b = b * inv - 0.5
        if inference:
            self.__dict__["_cache"] = (key, (tuple(w.detach() for w in ws), b.detach()))
        return ws, b

    def _inference(self) -> bool:
        return not self.training and not torch.is_grad_enabled()

    def _step(self) -> torch.Tensor:
        return self.act_max / (2**self.qconfig.a_bits - 1)

    def _float_train(self) -> bool:
        """Float mode with autograd or batch statistics: run BN as a layer, unfolded."""
        return self.qconfig is None and (self.training or torch.is_grad_enabled())


def _bn_fold(bn: nn.Module | None, out: int, bias: torch.Tensor | None, ref: torch.Tensor):
    """(per-channel gain, bias) of ``bn(x + bias)`` using running statistics."""
    b = bias if bias is not None else torch.zeros(out, dtype=ref.dtype, device=ref.device)
    if bn is None:
        return torch.ones(out, dtype=ref.dtype, device=ref.device), b
    g = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return g, (b - bn.running_mean) * g + bn.bias


class AkidaConv(AkidaBlock):
    """Full convolution -> BatchNorm -> activation, 'same' padding, stride 1 or 2."""

    def __init__(self, in_ch: int, out_ch: int, kernel: int = 3, stride: int = 1, act: Activation = "relu",
                 is_input_layer: bool = False, bn: bool = True):
        super().__init__(act, is_input_layer)
        self.kernel, self.stride = kernel, stride
        self.conv = nn.Conv2d(in_ch, out_ch, kernel, stride=stride, bias=not bn)
        self.bn = nn.BatchNorm2d(out_ch) if bn else None

    def _pad(self, x):
        if self.stride == 1 and self.kernel % 2 == 1:
            return x, self.kernel // 2  # symmetric: let the conv pad, no copy
        return same_pad(x, self.kernel, self.stride), 0

    def folded(self):
        g, b = _bn_fold(self.bn, self.conv.out_channels, self.conv.bias, self.conv.weight)
        return (self.conv.weight * g.view(-1, 1, 1, 1),), b

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x, p = self._pad(x)
        if self._float_train():
            z = F.conv2d(x, self.conv.weight, self.conv.bias, self.stride, p)
            if self.bn is not None:
                z = self.bn(z)
        else:
            (w,), b = self._forward_weights()
            z = F.conv2d(x, w, b, self.stride, p)
        if x.shape[1] == 1:
            # A 1-channel input is both NCHW- and NHWC-contiguous and torch then
            # picks NCHW for the output; force channels-last so every later layer
            # gets oneDNN's fast layout.
            z = z.contiguous(memory_format=torch.channels_last)
        return self._activate(z)


def _pointwise(y: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None) -> torch.Tensor:
    """1x1 convolution as a matrix product over channels-last pixels (2x faster than conv2d here)."""
    return F.linear(y.permute(0, 2, 3, 1), w.flatten(1), b).permute(0, 3, 1, 2)


class AkidaSeparable(AkidaBlock):
    """Depthwise 3x3 -> pointwise 1x1 -> BatchNorm -> activation (one Akida layer)."""

    def __init__(self, in_ch: int, out_ch: int, kernel: int = 3, stride: int = 1, act: Activation = "relu"):
        super().__init__(act)
        self.kernel, self.stride = kernel, stride
        self.dw = nn.Conv2d(in_ch, in_ch, kernel, stride=stride, groups=in_ch, bias=False)
        self.pw = nn.Conv2d(in_ch, out_ch, 1, bias=False)
        self.bn = nn.BatchNorm2d(out_ch)

    def folded(self):
        g, b = _bn_fold(self.bn, self.pw.out_channels, None, self.pw.weight)
        return (self.dw.weight, self.pw.weight * g.view(-1, 1, 1, 1)), b

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.stride == 1:
            x, p = x, self.kernel // 2
        else:
            x, p = same_pad(x, self.kernel, self.stride), 0
        if self._float_train():
            y = F.conv2d(x, self.dw.weight, None, self.stride, p, 1, self.dw.groups)
            z = self.bn(_pointwise(y, self.pw.weight, None))
        else:
            (dw, pw), b = self._forward_weights()
            z = _pointwise(F.conv2d(x, dw, None, self.stride, p, 1, self.dw.groups), pw, b)
        return self._activate(z)

    def _quantize(self, ws):
        bits = self.qconfig.w_bits
        # One scale for the depthwise part: it must factor out of the pointwise sum.
        return fake_quant_weight(ws[0], bits, per_channel=False), fake_quant_weight(ws[1], bits)


class AkidaDense(AkidaBlock):
    """(Global average pool ->) fully connected (-> BatchNorm) -> activation.

    Args:
        pool: the input is (N, C, H, W) and is averaged over H and W first
            (Akida: a spatial sum, whose 1/(H*W) folds into the step).
        bn: BatchNorm1d after the dense layer (the video encoder's projection).
    """

    def __init__(self, in_features: int, out_features: int, act: Activation = "relu6", pool: bool = False,
                 bn: bool = False, dropout: float = 0.0):
        super().__init__(act)
        self.pool = pool
        self.dropout = nn.Dropout(dropout) if dropout > 0 else None
        self.fc = nn.Linear(in_features, out_features)
        self.bn = nn.BatchNorm1d(out_features) if bn else None

    def folded(self):
        g, b = _bn_fold(self.bn, self.fc.out_features, self.fc.bias, self.fc.weight)
        return (self.fc.weight * g.view(-1, 1),), b

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.pool:
            x = x.mean(dim=(2, 3))
        if self.dropout is not None and self.training:  # eval-mode dropout still copies
            x = self.dropout(x)
        if self._float_train():
            z = self.fc(x)
            if self.bn is not None:
                z = self.bn(z)
        else:
            (w,), b = self._forward_weights()
            z = F.linear(x, w, b)
        return self._activate(z)
