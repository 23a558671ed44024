"""Noise for the spoken commands: machinery generators, file and UrbanSound8K loaders, mixing.

Modules, one job each:
    base        NOISE_CLASSES, the NoiseSource protocol, NoiseError, split-salted seeding
    procedural  ProceduralNoise / MachineryNoise: synthetic machinery classes
    speech_like BabbleNoise (synthetic talkers), ColouredNoise (white, pink)
    files       FileNoise: any WAV file or folder, decoded once and cached
    urbansound  UrbanSound8K: a real UrbanSound8K folder, fold 1 held out for test
    spec        noise_source(spec, split): a name or a path to a source
    mixing      mix / mix_parts / measure_snr_db / add_noise: SNR over the whole clip
"""

from .base import NOISE_CLASSES, SPLITS, NoiseError, NoiseSource, split_rng
from .files import AudioCache, FileNoise
from .mixing import PEAK, add_noise, measure_snr_db, mix, mix_parts
from .procedural import MachineryNoise, ProceduralNoise
from .spec import NOISE_NAMES, noise_source
from .speech_like import BabbleNoise, ColouredNoise
from .urbansound import US8K_CLASSES, UrbanSound8K

__all__ = [
    "NOISE_CLASSES", "NOISE_NAMES", "SPLITS", "US8K_CLASSES", "PEAK",
    "NoiseSource", "ProceduralNoise", "MachineryNoise", "BabbleNoise", "ColouredNoise", "FileNoise", "UrbanSound8K",
    "AudioCache", "NoiseError",
    "noise_source", "mix", "mix_parts", "measure_snr_db", "add_noise", "split_rng",
]
