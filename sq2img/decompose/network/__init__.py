"""The SuperDec network: model, weights, procedural training data, targets and training.

:mod:`.model` (the network), :mod:`.weights_io` (safetensors checkpoints; the shipped weights and
their ``MODEL_CARD.md`` are in ``weights/``), :mod:`.data` (procedural objects), :mod:`.losses`,
:mod:`.targets` (``python -m sq2img.decompose.network.targets``: training targets from the full
pipeline) and :mod:`.train` (``python -m sq2img.decompose.network.train``).
"""
