"""Making and measuring recognizers: augmentation, CTC training, evaluation, reports, shipping.

:mod:`.augment` (noise, rooms, microphones, camera faults, spectrogram and lip
warps), :mod:`.trainer` (float and quantization-aware CTC training),
:mod:`.evaluate` (accuracy on a corpus split under a condition),
:mod:`.report` (the paper's tables and SNR curves), :mod:`.energy` (MACs and
the Akida energy model), :mod:`.finetune` (adapting a model to new speakers),
:mod:`.ship` (model file + card).
"""
