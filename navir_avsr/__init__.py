"""navir_avsr: spoken-command corpus, emulated-Akida audio-visual speech recognition, decoding.

Usable alone, without any robot: build corpora, train and evaluate recognizers.
"""

__version__ = "0.1.0"
