"""Fixtures for the tests, benchmarks and demos: random-init policies with calibrated BatchNorm
(``random_policy``), small synthetic inputs in each on-disk format the converter reads (``synthetic``),
tiny random OneFormer / SegFormer checkpoints (``tiny_models``).

No module of the package imports this one at import time; only the demo commands
``safernav-convert tiny-model`` and ``safernav-convert sim-bag`` import it, when run.
"""
