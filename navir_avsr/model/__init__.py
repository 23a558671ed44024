"""The recognizer, inference only: features, the Akida-compatible network, decoding, model files.

:mod:`.features` (log-mel and lip windows), :mod:`.nn` (the 2-D-convolution
network, quantization, the integer backend, the AKD1000 checker),
:mod:`.decode` (CTC, grammar-constrained beam search), :mod:`.modelio` (the
model file), :mod:`.recognizer` (``Recognizer``: clip in, ``Command`` out).
Imports only :mod:`navir_avsr.lang` and :mod:`navir_avsr.media`; training
lives in :mod:`navir_avsr.training`.
"""
