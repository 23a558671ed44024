"""AKD1000 (Akida IP v1) compatibility checker for torch models.

The chip has four layer types (InputConvolutional, Convolutional,
SeparableConvolutional, FullyConnected), ReLU-style activations, 2x2 max
pooling and global average pooling (docs/reference.md section 4).  :func:`check_akd1000`
walks ``model.named_modules()`` and raises :class:`AkidaIncompatible` naming
the first offending layer; :func:`akd1000_problems` lists them all.

Rejected: 3-D (and 1-D, transposed, dilated, grouped) convolutions;
recurrence (RNN/LSTM/GRU and their cells); attention (MultiheadAttention,
Transformer*); non-square kernels or sizes other than 1, 3, 5, 7 (e.g. 1x7);
strides other than 1 or 2; pooling other than 2x2 max and global average
(e.g. 3x3 max pooling); normalisations that cannot fold into a threshold
(LayerNorm, GroupNorm, InstanceNorm); non-ReLU activations; and, in a
quantized model, weights wider than 4 bits past an input layer, input layers
wider than 8 bits or with more than 3 channels, activations wider than 4 bits,
and float layers left beside quantized ones.

Limitation: only modules are seen; operations written as functions inside a
``forward`` (``torch.matmul`` attention, ``F.max_pool2d``) are not.  The
NAVIR models use only the blocks of ``layers.py``.
"""

from __future__ import annotations

from torch import nn

from navir_avsr.errors import NavirError

from .layers import AkidaBlock, AkidaConv, AkidaSeparable

__all__ = ["AkidaIncompatible", "akd1000_problems", "check_akd1000"]


class AkidaIncompatible(NavirError, ValueError):
    """A model that the AKD1000 cannot run; the message names the layer."""


_RECURRENT = (nn.RNNBase, nn.RNNCellBase)
_ATTENTION = (nn.MultiheadAttention, nn.Transformer, nn.TransformerEncoder, nn.TransformerDecoder,
              nn.TransformerEncoderLayer, nn.TransformerDecoderLayer)
_BAD_NORM = (nn.LayerNorm, nn.GroupNorm, nn.InstanceNorm1d, nn.InstanceNorm2d, nn.InstanceNorm3d, nn.LocalResponseNorm)
_OK_ACT = (nn.ReLU, nn.ReLU6)
_BAD_ACT = (nn.Sigmoid, nn.Tanh, nn.GELU, nn.SiLU, nn.ELU, nn.SELU, nn.LeakyReLU, nn.PReLU, nn.Softplus, nn.Mish,
            nn.Hardswish, nn.Hardsigmoid, nn.Softmax, nn.LogSoftmax, nn.Hardtanh)
# Modules with no compute of their own, or whose compute folds away.
_NEUTRAL = (nn.Sequential, nn.ModuleList, nn.ModuleDict, nn.Identity, nn.Flatten, nn.Dropout,
            nn.BatchNorm1d, nn.BatchNorm2d, nn.Linear, nn.AdaptiveAvgPool2d)
_KERNELS = (1, 3, 5, 7)


def _pair(v) -> tuple[int, int]:
    return tuple(v) if isinstance(v, (tuple, list)) else (v, v)


def _conv_problem(m: nn.Conv2d) -> str | None:
    kh, kw = _pair(m.kernel_size)
    if kh != kw or kh not in _KERNELS:
        return f"kernel {kh}x{kw} is not supported (square 1, 3, 5 or 7 only)"
    if _pair(m.dilation) != (1, 1):
        return f"dilation {m.dilation} is not supported"
    s = _pair(m.stride)
    if s[0] != s[1] or s[0] not in (1, 2):
        return f"stride {m.stride} is not supported (1 or 2)"
    if m.groups not in (1, m.in_channels):
        return f"grouped convolution (groups={m.groups}) is not supported"
    if m.groups == m.in_channels and m.in_channels > 1 and kh == 1:
        return "a 1x1 depthwise convolution is not supported"
    return None


def _module_problem(name: str, m: nn.Module) -> str | None:
    if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d)):
        return "3-D convolution: the AKD1000 has none (encode frames one at a time, then convolve over time in 2-D)"
    if isinstance(m, (nn.Conv1d, nn.ConvTranspose1d)):
        return "1-D convolution: use a Conv2d over a width-1 axis"
    if isinstance(m, (nn.ConvTranspose2d,)):
        return "transposed convolution is not supported"
    if isinstance(m, _RECURRENT):
        return f"recurrence ({type(m).__name__}) does not exist on the AKD1000"
    if isinstance(m, _ATTENTION):
        return f"attention ({type(m).__name__}) does not exist on the AKD1000"
    if isinstance(m, nn.Conv2d):
        return _conv_problem(m)
    if isinstance(m, (nn.MaxPool1d, nn.MaxPool3d, nn.AvgPool1d, nn.AvgPool3d)):
        return f"{type(m).__name__} is not supported"
    if isinstance(m, nn.MaxPool2d):
        k, s = _pair(m.kernel_size), _pair(m.stride if m.stride is not None else m.kernel_size)
        if k != (2, 2) or s != (2, 2):
            return f"max pooling {k[0]}x{k[1]} stride {s[0]} is not supported (2x2, stride 2 only)"
        return None
    if isinstance(m, nn.AvgPool2d):
        return "windowed average pooling is not supported (global average pooling only)"
    if isinstance(m, nn.AdaptiveAvgPool2d) and _pair(m.output_size) != (1, 1):
        return f"adaptive average pooling to {m.output_size} is not supported (global only)"
    if isinstance(m, (nn.AdaptiveMaxPool1d, nn.AdaptiveMaxPool2d, nn.AdaptiveMaxPool3d, nn.AdaptiveAvgPool1d,
                      nn.AdaptiveAvgPool3d)):
        return f"{type(m).__name__} is not supported"
    if isinstance(m, _BAD_NORM):
        return f"{type(m).__name__} cannot fold into the layer thresholds"
    if isinstance(m, _OK_ACT):  # before _BAD_ACT: torch's ReLU6 is a Hardtanh
        return None
    if isinstance(m, _BAD_ACT):
        return f"activation {type(m).__name__} is not supported (ReLU / bounded ReLU only)"
    if isinstance(m, nn.Embedding):
        return "embedding lookups are not supported"
    return None


def _quant_problems(model: nn.Module) -> list[tuple[str, str]]:
    blocks = [(n, b) for n, b in model.named_modules() if isinstance(b, AkidaBlock)]
    if not any(b.quantized for _, b in blocks):
        return []
    out = []
    for name, b in blocks:
        if b.qconfig is None:
            out.append((name, "float layer in a quantized model"))
            continue
        w, a = b.qconfig.w_bits, b.qconfig.a_bits
        if b.is_input_layer:
            in_ch = b.conv.in_channels if isinstance(b, AkidaConv) else None
            if w > 8:
                out.append((name, f"{w}-bit weights on the input layer (8 at most)"))
            if in_ch is not None and in_ch not in (1, 3):
                out.append((name, f"input layer with {in_ch} channels (1 or 3)"))
        elif w > 4:
            out.append((name, f"{w}-bit weights past the first layer (4 at most; 8 only on the input layer)"))
        if b.is_input_layer and isinstance(b, AkidaSeparable):
            out.append((name, "an input layer must be a full convolution"))
        if b.act != "none" and a > 4:
            out.append((name, f"{a}-bit activations (4 at most)"))
    return out


def akd1000_problems(model: nn.Module) -> list[tuple[str, str]]:
    """Every (layer name, reason) the AKD1000 rejects in ``model`` (empty if compatible)."""
    problems: list[tuple[str, str]] = []
    for name, m in model.named_modules():
        reason = _module_problem(name, m)
        if reason is not None:
            problems.append((name or type(m).__name__, reason))
    problems += _quant_problems(model)
    return problems


def check_akd1000(model: nn.Module) -> None:
    """Raise :class:`AkidaIncompatible` naming the first offending layer, if any.

    Raises:
        AkidaIncompatible: ``"layer 'enc.rnn': recurrence (LSTM) ..."``, with
            the count of further problems.
    """
    problems = akd1000_problems(model)
    if problems:
        name, reason = problems[0]
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise AkidaIncompatible(f"layer {name!r}: {reason}{more}")
