"""navir_avsr: spoken-command corpus, emulated-Akida audio-visual speech recognition, decoding.

Usable alone, without any robot: build corpora, train and evaluate recognizers.
"""

from navir_avsr.errors import NavirError
from navir_avsr.runtime.versions import __version__

__all__ = ["__version__", "NavirError", "Recognition", "RecognitionError", "Recognizer"]


def __getattr__(name: str):
    # Lazy, so that importing navir_avsr (e.g. for the corpus) does not import torch.
    if name in ("Recognizer", "Recognition", "RecognitionError"):
        from navir_avsr.model import recognizer

        return getattr(recognizer, name)
    raise AttributeError(f"module 'navir_avsr' has no attribute {name!r}")
