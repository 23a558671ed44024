"""The NAVIR recognizer in torch, under the AKD1000's constraints.

- :mod:`.layers`   Akida-compatible blocks (float and fake-quantized modes)
- :mod:`.akidanet` the AkidaNet backbone
- :mod:`.navir`    encoders, head and the :class:`NavirAVSR` model
- :mod:`.quant`    quantization-aware training, export, firing rates
- :mod:`.integer`  integer-only inference of an exported model (numpy)
- :mod:`.check`    AKD1000 compatibility checker
"""

from .akidanet import AkidaNet
from .check import AkidaIncompatible, akd1000_problems, check_akd1000
from .navir import MODALITIES, ImageEncoder, NavirAVSR, PredictorHead, SpectrogramEncoder, TemporalVideoEncoder

__all__ = [
    "AkidaNet",
    "AkidaIncompatible",
    "akd1000_problems",
    "check_akd1000",
    "MODALITIES",
    "ImageEncoder",
    "NavirAVSR",
    "PredictorHead",
    "SpectrogramEncoder",
    "TemporalVideoEncoder",
]
