"""AkidaNet backbone (akida_models ``akidanet_imagenet`` layout) with a width multiplier.

Layout (paper Appendix B): ``conv_0`` .. ``conv_3`` full 3x3 convolutions
(``conv_0`` and ``conv_2`` strided), ``separable_4`` .. ``separable_13``
separable 3x3 convolutions (``separable_4``, ``separable_6``, ``separable_12``
strided), each conv -> BN -> ReLU, filters 32 -> 1024 scaled by ``alpha``.
The output is the (N, C, H', W') map of ``separable_13``; the global average
pool lives in the dense projection that follows (:class:`AkidaDense` with
``pool=True``), as on the chip where the pool folds into the next layer.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn

from .layers import AkidaConv, AkidaSeparable

__all__ = ["AkidaNet", "akidanet_layout"]


def akidanet_layout(alpha: float) -> list[tuple[str, str, int, int]]:
    """(name, kind, filters, stride) of every block; kind is ``conv`` or ``separable``."""

    def f(n: int) -> int:
        return max(1, int(n * alpha))

    spec = [("conv_0", "conv", 32, 2), ("conv_1", "conv", 64, 1), ("conv_2", "conv", 128, 2),
            ("conv_3", "conv", 128, 1), ("separable_4", "separable", 256, 2), ("separable_5", "separable", 256, 1),
            ("separable_6", "separable", 512, 2)]
    spec += [(f"separable_{i}", "separable", 512, 1) for i in range(7, 12)]
    spec += [("separable_12", "separable", 1024, 2), ("separable_13", "separable", 1024, 1)]
    return [(name, kind, f(n), s) for name, kind, n, s in spec]


class AkidaNet(nn.Module):
    """The AkidaNet feature extractor.

    Args:
        alpha: width multiplier (NAVIR paper: 0.25; GRID: 0.5).
        in_channels: 1 (grey lip frames, spectrograms).

    Input: (N, in_channels, H, W) real values in [0, 1] (the uint8 input
    divided by 255: the Rescaling layer of AkidaNet, kept outside so the first
    layer sees exactly ``uint8 / 255``).  Output: (N, 1024*alpha, H/32, W/32).
    """

    def __init__(self, alpha: float = 0.25, in_channels: int = 1):
        super().__init__()
        self.alpha = alpha
        layers: list[tuple[str, nn.Module]] = []
        c = in_channels
        for name, kind, n, stride in akidanet_layout(alpha):
            if kind == "conv":
                block = AkidaConv(c, n, 3, stride, act="relu", is_input_layer=(name == "conv_0"))
            else:
                block = AkidaSeparable(c, n, 3, stride, act="relu")
            layers.append((name, block))
            c = n
        self.blocks = nn.Sequential(OrderedDict(layers))
        self.out_channels = c

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.blocks(x)
