"""The ``transformers`` segmentation backends: OneFormer and SegFormer, in ADE20K-150's id space.

* :class:`OneFormerSegmenter` - ``OneFormerForUniversalSegmentation`` (default
  ``shi-labs/oneformer_ade20k_swin_large``, or any local folder). The semantic task prompt "the task is
  semantic" is fed as its hard-coded CLIP token ids, so no tokenizer or vocabulary is downloaded, and
  the image processor is loaded with ``class_info_file=None`` so it never fetches the panoptic
  class-info JSON either: inference needs nothing beyond the model folder. When the folder does hold a
  tokenizer, the ids are checked against it (:func:`check_task_token_ids`), since a checkpoint trained
  with another vocabulary would silently get a wrong task prompt.
* :class:`SegFormerSegmenter` - ``SegformerForSemanticSegmentation``: the same id space from a much
  smaller network, so far cheaper on a CPU (``bench/bench_deploy.py`` times both; SegFormer weights
  are under NVIDIA's non-commercial licence).

Both implement :class:`~lerobot_safernav.segmentation.base.Segmenter`; ``make_segmenter`` builds them.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lerobot_safernav.segmentation.base import (
    ADE20K_TRAVERSABLE_IDS,
    DEFAULT_ONEFORMER_ID,
    DEFAULT_SEGFORMER_ID,
    ModelNotAvailableError,
    _check_images,
    _weights_fingerprint,
    model_unavailable_message,
    parse_class_ids,
    resolve_device,
    traversable_from_semantic,
)

# CLIP BPE ids of OneFormer's task prompt "the task is semantic" (<start> the task is seman tic
# <end>), as OneFormerProcessor tokenizes it; padded with 0 to the model's task_seq_len (77).
# OneFormer reads these ids as floats through an MLP, so they must be exact.
ONEFORMER_SEMANTIC_TASK_TOKEN_IDS: tuple[int, ...] = (49406, 518, 10549, 533, 29119, 1550, 49407)
ONEFORMER_TASK_SEQ_LEN = 77


class TaskTokenMismatchError(ValueError):
    """A OneFormer checkpoint's own tokenizer encodes the semantic task prompt with other ids than
    :data:`ONEFORMER_SEMANTIC_TASK_TOKEN_IDS`, which this module feeds to the model."""


def semantic_task_inputs(batch_size: int, seq_len: int = ONEFORMER_TASK_SEQ_LEN):
    """OneFormer ``task_inputs`` for the semantic task: a (batch_size, seq_len) int64 tensor."""
    import torch

    if seq_len < len(ONEFORMER_SEMANTIC_TASK_TOKEN_IDS):
        raise ValueError(
            f"task_seq_len {seq_len} is shorter than the semantic prompt's {len(ONEFORMER_SEMANTIC_TASK_TOKEN_IDS)} tokens"
        )
    row = list(ONEFORMER_SEMANTIC_TASK_TOKEN_IDS) + [0] * (seq_len - len(ONEFORMER_SEMANTIC_TASK_TOKEN_IDS))
    return torch.tensor([row] * batch_size, dtype=torch.int64)


ONEFORMER_SEMANTIC_TASK_PROMPT = "the task is semantic"  # OneFormerProcessor: f"the task is {task}"
_TOKENIZER_FILES = ("tokenizer.json", "vocab.json")


def _local_tokenizer(model_id: str, revision: str | None):
    """The tokenizer stored with the checkpoint (a local folder, or a Hub snapshot already in the
    cache), or None when there is none: the check is then skipped, never downloaded for."""
    from transformers import AutoTokenizer

    folder = Path(model_id)
    if folder.is_dir():
        if not any((folder / name).is_file() for name in _TOKENIZER_FILES):
            return None
        return AutoTokenizer.from_pretrained(str(folder))
    try:
        return AutoTokenizer.from_pretrained(model_id, revision=revision, local_files_only=True)
    except (OSError, ValueError, TypeError):  # no tokenizer files in the cached snapshot
        return None


def tokenized_task_ids(tokenizer, seq_len: int = ONEFORMER_TASK_SEQ_LEN) -> tuple[int, ...]:
    """The semantic prompt's ids as OneFormerProcessor computes them (padded to ``seq_len``, ids times
    attention mask), without the zero padding."""
    tokens = tokenizer(
        [ONEFORMER_SEMANTIC_TASK_PROMPT], padding="max_length", max_length=seq_len, truncation=True
    )
    ids = [int(i) * int(m) for i, m in zip(tokens["input_ids"][0], tokens["attention_mask"][0], strict=True)]
    while ids and ids[-1] == 0:
        ids.pop()
    return tuple(ids)


def check_task_token_ids(
    model_id: str, revision: str | None = None, seq_len: int = ONEFORMER_TASK_SEQ_LEN
) -> str:
    """Compare the hard-coded task ids with the ones the checkpoint's own tokenizer gives, when it has
    one; raise :class:`TaskTokenMismatchError` naming the folder and both id lists if they differ.
    Returns "matched" or "no tokenizer" (for provenance)."""
    tokenizer = _local_tokenizer(model_id, revision)
    if tokenizer is None:
        return "no tokenizer"
    found = tokenized_task_ids(tokenizer, seq_len)
    if found != ONEFORMER_SEMANTIC_TASK_TOKEN_IDS:
        raise TaskTokenMismatchError(
            f"{model_id}: its tokenizer encodes the OneFormer task prompt '{ONEFORMER_SEMANTIC_TASK_PROMPT}' as "
            f"{list(found)}, but lerobot_safernav feeds the CLIP ids {list(ONEFORMER_SEMANTIC_TASK_TOKEN_IDS)} "
            "(ONEFORMER_SEMANTIC_TASK_TOKEN_IDS); this checkpoint was trained with another vocabulary, so its masks "
            "would be wrong - use a CLIP-tokenizer OneFormer checkpoint (e.g. shi-labs/oneformer_ade20k_swin_large)"
        )
    return "matched"


class _HFSemanticSegmenter:
    """Shared loading, batching, device handling and provenance of the ``transformers`` backends:
    ``model_id_or_path`` (by default the backend's ``default_model_id``) at ``revision``."""

    backend = "hf"
    default_model_id: ClassVar[str]

    def __init__(
        self,
        model_id_or_path: str | None = None,
        *,
        revision: str | None = None,
        device: str | None = None,
        batch_size: int = 8,
        class_ids: Iterable[int] = ADE20K_TRAVERSABLE_IDS,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.model_id = str(self.default_model_id if model_id_or_path is None else model_id_or_path)
        self.revision = revision
        self.device = resolve_device(device)
        self.batch_size = int(batch_size)
        self.class_ids = parse_class_ids(class_ids)
        self.model, self.processor = self._load_or_explain(self.model_id, revision)
        self.model.to(self.device).eval()
        self._loaded()

    def _load(self, model_id: str, revision: str | None):  # pragma: no cover - overridden
        raise NotImplementedError

    def _loaded(self) -> None:
        """What a backend reads off its loaded checkpoint (nothing by default)."""

    def _load_or_explain(self, model_id: str, revision: str | None):
        """``_load``, with transformers' bare "Can't load ..." OSError turned into one that says what to do."""
        from huggingface_hub.errors import HFValidationError

        try:
            return self._load(model_id, revision)
        except (
            OSError,
            HFValidationError,
        ) as err:  # HFValidationError: a path that does not exist, read as a repo id
            raise ModelNotAvailableError(model_unavailable_message(self.backend, model_id, err)) from err

    def _forward_batch(self, images: list[np.ndarray]) -> list[np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    def semantic_maps(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        images = _check_images(images)
        maps: list[np.ndarray] = []
        for start in range(0, len(images), self.batch_size):
            maps.extend(self._forward_batch(images[start : start + self.batch_size]))
        return maps

    def traversable_masks(
        self, images: Sequence[np.ndarray], keys: Sequence[str] | None = None
    ) -> list[np.ndarray]:
        return [traversable_from_semantic(m, self.class_ids) for m in self.semantic_maps(images)]

    def resolved_revision(self) -> str | None:
        """The revision asked for, else the Hub commit the weights came from, else a hash of a local folder."""
        if self.revision:
            return self.revision
        commit = getattr(self.model.config, "_commit_hash", None)
        if commit:
            return commit
        folder = Path(self.model_id)
        return _weights_fingerprint(folder) if folder.is_dir() else None

    def provenance(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "model_id": self.model_id,
            "revision": self.resolved_revision(),
            "class_ids": list(self.class_ids),
            "label_space": "ADE20K-150 (0-indexed)",
        }


class OneFormerSegmenter(_HFSemanticSegmenter):
    """OneFormer (ADE20K) semantic segmentation through ``transformers``, fully offline after the
    model download: the task prompt is hard-coded token ids, the class-info file is not loaded."""

    backend = "oneformer"
    default_model_id = DEFAULT_ONEFORMER_ID

    def _loaded(self) -> None:
        self.task_seq_len = int(getattr(self.model.config, "task_seq_len", ONEFORMER_TASK_SEQ_LEN))
        self.task_token_check = check_task_token_ids(self.model_id, self.revision, self.task_seq_len)

    def provenance(self) -> dict[str, Any]:
        """The shared provenance plus whether the task ids were checked against the checkpoint's tokenizer."""
        return {
            **super().provenance(),
            "task_token_ids": list(ONEFORMER_SEMANTIC_TASK_TOKEN_IDS),
            "task_token_check": self.task_token_check,
        }

    def _load(self, model_id: str, revision: str | None):
        from transformers import OneFormerForUniversalSegmentation, OneFormerImageProcessor

        # class_info_file=None: the ADE checkpoints point it at a JSON on the Hub, which only
        # panoptic/instance post-processing and training text inputs need - not the semantic task.
        processor = OneFormerImageProcessor.from_pretrained(model_id, revision=revision, class_info_file=None)
        model = OneFormerForUniversalSegmentation.from_pretrained(model_id, revision=revision)
        return model, processor

    def _forward_batch(self, images: list[np.ndarray]) -> list[np.ndarray]:
        import torch

        encoded = self.processor(images=images, task_inputs=["semantic"] * len(images), return_tensors="pt")
        inputs = {
            "pixel_values": encoded["pixel_values"].to(self.device),
            "pixel_mask": encoded["pixel_mask"].to(self.device),
            "task_inputs": semantic_task_inputs(len(images), self.task_seq_len).to(self.device),
        }
        with torch.inference_mode():
            outputs = self.model(**inputs)
            maps = self.processor.post_process_semantic_segmentation(
                outputs, target_sizes=[img.shape[:2] for img in images]
            )
        return [m.detach().to("cpu").numpy().astype(np.int64) for m in maps]


class SegFormerSegmenter(_HFSemanticSegmenter):
    """SegFormer (ADE20K) semantic segmentation through ``transformers``: same ids, a smaller network."""

    backend = "segformer"
    default_model_id = DEFAULT_SEGFORMER_ID

    def _load(self, model_id: str, revision: str | None):
        from transformers import SegformerForSemanticSegmentation, SegformerImageProcessor

        processor = SegformerImageProcessor.from_pretrained(model_id, revision=revision)
        model = SegformerForSemanticSegmentation.from_pretrained(model_id, revision=revision)
        return model, processor

    def _forward_batch(self, images: list[np.ndarray]) -> list[np.ndarray]:
        import torch

        encoded = self.processor(images=images, return_tensors="pt")
        with torch.inference_mode():
            outputs = self.model(pixel_values=encoded["pixel_values"].to(self.device))
            maps = self.processor.post_process_semantic_segmentation(
                outputs, target_sizes=[img.shape[:2] for img in images]
            )
        return [m.detach().to("cpu").numpy().astype(np.int64) for m in maps]
