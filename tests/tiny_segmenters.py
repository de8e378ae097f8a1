"""Tiny random-init segmentation models for the tests, built once per test session, offline.

The builders live in ``lerobot_safernav.testing.tiny_models`` (the CLI's ``tiny-model`` command and the
benchmark use them too); this module only caches their output folders across test modules.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from lerobot_safernav.testing.tiny_models import build_tiny_oneformer, build_tiny_segformer

_CACHE: dict[str, Path] = {}


def tiny_oneformer_dir(tmp_path_factory) -> Path:
    if "oneformer" not in _CACHE:
        _CACHE["oneformer"] = build_tiny_oneformer(tmp_path_factory.mktemp("tiny_oneformer"))
    return _CACHE["oneformer"]


def tiny_segformer_dir(tmp_path_factory) -> Path:
    if "segformer" not in _CACHE:
        _CACHE["segformer"] = build_tiny_segformer(tmp_path_factory.mktemp("tiny_segformer"))
    return _CACHE["segformer"]


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """Tiny models on a shared 2-core machine run ~20x faster with one intra-op thread than with
    two competing ones (measured: 0.03 s vs 0.8 s per frame under load); restored afterwards."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
