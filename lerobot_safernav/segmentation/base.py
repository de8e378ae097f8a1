"""Binary traversability masks from RGB frames, shared by dataset conversion and deployment.

SAFER-Nav labels a pixel traversable when OneFormer (trained on ADE20K) assigns it one of the
floor-related ADE20K-150 classes 3 (floor), 13 (earth, ground) and 29 (field); every other class is
not traversable. All backends here implement one small interface, :class:`Segmenter`:

* ``semantic_maps(images)`` -> one (H, W) int64 map of ADE20K-150 ids (0-indexed) per image;
* ``traversable_masks(images, keys=None)`` -> one (H, W) bool mask per image.

Backends:

* ``OneFormerSegmenter`` and ``SegFormerSegmenter`` (``hf``): the ``transformers`` models in
  ADE20K-150's id space (OneFormer by default, as the paper);
* ``DistilledSegmenter`` (``floor_segmenter``): a small network distilled from a dataset's own masks
  (``safernav-distill-segmenter``), for CPU robots;
* :class:`PrecomputedMaskFolder` - masks computed elsewhere, read from PNG files.
* :class:`EmptyMaskSegmenter` - placeholder masks with every pixel NON-traversable, for throughput
  measurements without a model or for adding real masks later; datasets record them as placeholders
  (:func:`mask_source_of_provenance`), and training refuses them.

``segmenters.make_segmenter`` builds any of them from a one-string spec (the CLI's ``--segmenter``).
Model backends run batched, on CUDA when it is available unless a device is given. A Hub model
that is not in the local cache while offline raises :class:`ModelNotAvailableError`, which says how
to fetch it and which alternatives need no download.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from lerobot_safernav.image_ops import center_crop_to_aspect

# ADE20K-150, 0-indexed as OneFormer/SegFormer output them: 3 floor, 13 earth/ground, 29 field.
ADE20K_TRAVERSABLE_IDS: tuple[int, ...] = (3, 13, 29)
DEFAULT_ONEFORMER_ID = "shi-labs/oneformer_ade20k_swin_large"
DEFAULT_SEGFORMER_ID = "nvidia/segformer-b0-finetuned-ade-512-512"
MASK_FILE_SUFFIX = ".png"


class SegmentationError(RuntimeError):
    """A segmenter could not produce a mask (the message names the model, file or key at fault)."""


class ModelNotAvailableError(OSError):
    """A segmentation model could not be loaded from the local Hugging Face cache or folder.

    An OSError, like the ``transformers`` error it replaces, so callers catching that still work."""


def traversable_from_semantic(
    semantic_map: np.ndarray, class_ids: Iterable[int] = ADE20K_TRAVERSABLE_IDS
) -> np.ndarray:
    """Binary traversability mask of a semantic map: True where the class id is in ``class_ids``."""
    semantic_map = np.asarray(semantic_map)
    if semantic_map.ndim != 2:
        raise ValueError(f"semantic map must be (H, W), got shape {semantic_map.shape}")
    return np.isin(semantic_map, np.fromiter(class_ids, dtype=np.int64))


def parse_class_ids(spec: str | Iterable[int]) -> tuple[int, ...]:
    """``"3,13,29"`` or an iterable of ints -> a sorted tuple of distinct non-negative class ids."""
    if isinstance(spec, str):
        try:
            ids = [int(part) for part in spec.split(",") if part.strip()]
        except ValueError as err:
            raise ValueError(f"class ids '{spec}' must be comma-separated integers, e.g. '3,13,29'") from err
    else:
        ids = [int(i) for i in spec]
    if not ids or any(i < 0 for i in ids):
        raise ValueError(f"class ids {spec!r} must be a non-empty list of non-negative integers")
    return tuple(sorted(set(ids)))


def resolve_device(device: str | None) -> str:
    """``None`` -> "cuda" when a GPU is visible, else "cpu"; anything else is returned unchanged."""
    if device is not None:
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


@runtime_checkable
class Segmenter(Protocol):
    """What conversion and deployment need from a segmentation backend."""

    def semantic_maps(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        """One (H, W) int64 ADE20K-150 id map per (H, W, 3) uint8 RGB image, at the image's size."""
        ...

    def traversable_masks(
        self, images: Sequence[np.ndarray], keys: Sequence[str] | None = None
    ) -> list[np.ndarray]:
        """One (H, W) bool traversability mask per image. ``keys`` name the frames (used by
        :class:`PrecomputedMaskFolder`; model backends ignore them)."""
        ...

    def provenance(self) -> dict[str, Any]:
        """What produced the masks: backend, model id, revision, class ids (for dataset cards)."""
        ...


def _check_images(images: Sequence[np.ndarray]) -> list[np.ndarray]:
    checked = []
    for i, img in enumerate(images):
        img = np.asarray(img)
        if img.ndim != 3 or img.shape[-1] != 3 or img.dtype != np.uint8:
            raise ValueError(f"image {i} must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
        checked.append(np.require(img, requirements=["C", "W"]))  # torch warns on read-only arrays
    return checked


def _weights_fingerprint(folder: Path) -> str | None:
    """sha256 (first 16 hex digits) of a local model folder's weight files, as a revision stand-in."""
    files = sorted(p for p in folder.iterdir() if p.suffix in (".safetensors", ".bin") and p.is_file())
    if not files:
        return None
    digest = hashlib.sha256()
    for path in files:
        with path.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    return "sha256:" + digest.hexdigest()[:16]


def model_unavailable_message(backend: str, model_id: str, err: BaseException) -> str:
    """One line saying why ``model_id`` did not load and what to do: fetch it into the cache on a
    machine with internet, point at a local folder, or use a backend that needs no download
    (transformers' own message is kept in the chained exception, shown with ``--debug``)."""
    alternatives = (
        "alternatives: --segmenter segformer[:MODEL_ID_OR_DIR] or masks:PNG_FOLDER (precomputed masks)"
    )
    if Path(model_id).is_dir():
        cause = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        return (
            f"{backend} model folder '{model_id}' could not be loaded ({cause}); it needs the files save_pretrained "
            f"writes (config.json, weights, preprocessor_config.json); {alternatives}"
        )
    if model_id.startswith((".", "/", "~")) or model_id.count("/") > 1:
        return f"{backend} model folder '{model_id}' does not exist; pass an existing folder or a Hub model id; {alternatives}"
    return (
        f"{backend} model '{model_id}' is not in the local Hugging Face cache and could not be downloaded (offline, "
        f"no network, or no such repo): on a machine with internet run `huggingface-cli download {model_id}` "
        f"(or `hf download {model_id}`) and copy ~/.cache/huggingface/hub here, or pass a downloaded folder with "
        f"--segmenter {backend}:DIR; {alternatives}"
    )


class PrecomputedMaskFolder:
    """Traversability masks computed elsewhere, one PNG per frame.

    Naming: ``<folder>/<key>.png`` where ``key`` is the frame's key given by the data source,
    ``<trajectory>/<frame index>`` - the layout of a ViNT trajectory folder (``<traj>/<i>.jpg`` ->
    ``<folder>/<traj>/<i>.png``); see ``dataset_conversion.sources`` for each source's keys.

    Values: any PNG mode; a pixel is traversable when it is nonzero (in any colour channel,
    alpha ignored), so 0/1, 0/255 and 3-channel 0/255 masks all work. This is a *binary* mask
    convention: the class-id rule must already have been applied.

    Size: either the size of the frame passed in, or the size of the source frame before ViNT's
    4:3 centre crop (the mask is then cropped the same way as the RGB frame).
    """

    backend = "precomputed_png"

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise FileNotFoundError(f"mask folder '{self.folder}' does not exist")

    def mask_path(self, key: str) -> Path:
        return self.folder / f"{key}{MASK_FILE_SUFFIX}"

    def read_mask(self, key: str) -> np.ndarray:
        """The stored mask of frame ``key`` as an (H, W) bool array, at its stored size."""
        from PIL import Image

        path = self.mask_path(key)
        if not path.is_file():
            raise SegmentationError(f"{path}: precomputed mask for frame '{key}' not found")
        try:
            with Image.open(path) as pil:
                pil.load()
                arr = np.asarray(pil)
        except Exception as err:  # PIL raises several types for corrupt files
            raise SegmentationError(f"{path}: unreadable mask PNG ({err})") from err
        if arr.ndim == 3:
            arr = arr[..., :3].max(axis=-1) if arr.shape[-1] >= 3 else arr[..., 0]
        return arr != 0

    def traversable_masks(
        self, images: Sequence[np.ndarray], keys: Sequence[str] | None = None
    ) -> list[np.ndarray]:
        if keys is None or len(keys) != len(images):
            raise SegmentationError(f"{self.folder}: precomputed masks need one frame key per image")
        masks = []
        for img, key in zip(images, keys, strict=True):
            mask = self.read_mask(key)
            target = tuple(np.asarray(img).shape[:2])
            if mask.shape != target:
                cropped = center_crop_to_aspect(mask)
                if cropped.shape != target:
                    raise SegmentationError(
                        f"{self.mask_path(key)}: mask is {mask.shape[0]}x{mask.shape[1]} (HxW); expected the frame's "
                        f"{target[0]}x{target[1]} or the uncropped source frame's size"
                    )
                mask = cropped
            masks.append(mask)
        return masks

    def semantic_maps(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        raise SegmentationError(f"{self.folder}: precomputed binary masks carry no semantic ids")

    def provenance(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "model_id": str(self.folder),
            "revision": None,
            "class_ids": None,
            "label_space": "binary PNG, nonzero = traversable",
        }


class EmptyMaskSegmenter:
    """Placeholder masks, every pixel NON-traversable (all False): conversion without a model, for
    throughput baselines or data whose real masks are added later - never for training as is."""

    backend = "none"

    def semantic_maps(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        return [np.zeros(np.asarray(img).shape[:2], dtype=np.int64) for img in _check_images(images)]

    def traversable_masks(
        self, images: Sequence[np.ndarray], keys: Sequence[str] | None = None
    ) -> list[np.ndarray]:
        return [np.zeros(np.asarray(img).shape[:2], dtype=bool) for img in _check_images(images)]

    def provenance(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "model_id": None,
            "revision": None,
            "class_ids": None,
            "label_space": "placeholder: every pixel non-traversable",
            "placeholder": True,
        }
