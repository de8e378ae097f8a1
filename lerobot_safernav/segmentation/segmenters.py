"""Every segmenter by a one-string spec (the ``--segmenter`` of the console scripts and the ROS 2 node),
and the mask-source record a dataset keeps of the one that made its masks.

The backends live in ``base`` (interface, PNG folders, placeholders), ``hf``
(OneFormer, SegFormer) and ``floor_segmenter`` (the distilled one); this module only picks one.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from lerobot_safernav import schema
from lerobot_safernav.segmentation.base import (
    ADE20K_TRAVERSABLE_IDS,
    EmptyMaskSegmenter,
    PrecomputedMaskFolder,
    Segmenter,
    parse_class_ids,
)
from lerobot_safernav.segmentation.hf import OneFormerSegmenter, SegFormerSegmenter

SEGMENTER_SPEC_HELP = (
    "'oneformer[:MODEL_ID_OR_DIR]' (default model shi-labs/oneformer_ade20k_swin_large), "
    "'segformer[:MODEL_ID_OR_DIR]', 'distilled:DIR_OR_HUB_ID' (a floor segmenter made by safernav-distill-segmenter), "
    "'masks:PNG_FOLDER' (precomputed masks), or 'none' (placeholder masks: every "
    "pixel NON-traversable, recorded as placeholders; only for throughput tests or adding real masks later)"
)

# provenance backend -> the --segmenter kind recorded as the dataset's mask source (schema.mask_source_record)
_MASK_SOURCE_BACKENDS = {
    "oneformer": "oneformer",
    "segformer": "segformer",
    "precomputed_png": "masks",
    "distilled": "distilled",
    "none": "none",
}


def mask_source_of_provenance(provenance: dict[str, Any], model_id: str | None = None) -> dict[str, Any]:
    """The dataset metadata record (:func:`lerobot_safernav.schema.mask_source_record`) of masks made by
    a segmenter with this ``provenance()``; ``model_id`` overrides the provenance's (e.g. a folder name
    instead of a machine-specific absolute path)."""
    backend = _MASK_SOURCE_BACKENDS.get(provenance.get("backend"), str(provenance.get("backend")))
    return schema.mask_source_record(
        backend,
        model_id=provenance.get("model_id") if model_id is None else model_id,
        revision=provenance.get("revision"),
        class_ids=provenance.get("class_ids"),
        label_space=provenance.get("label_space"),
        **({"teacher": provenance["teacher"]} if "teacher" in provenance else {}),
    )


def check_segmenter_spec(spec: str) -> tuple[str, str]:
    """(kind, argument) of a segmenter ``spec``, refusing (``ValueError``) an unknown kind or a missing
    argument, and (``FileNotFoundError``) a ``masks:`` folder that does not exist: what a command checks
    before it loads a policy, so that a mistyped ``--segmenter`` is answered at once."""
    kind, _, arg = spec.partition(":")
    kind, arg = kind.strip().lower(), arg.strip()
    if kind not in ("oneformer", "segformer", "distilled", "masks", "none"):
        raise ValueError(f"unknown segmenter spec '{spec}'; expected {SEGMENTER_SPEC_HELP}")
    if kind == "distilled" and not arg:
        raise ValueError(
            "segmenter spec 'distilled:' needs a folder or Hub id, e.g. 'distilled:outputs/floor_seg'"
        )
    if kind == "masks":
        if not arg:
            raise ValueError("segmenter spec 'masks:' needs a folder, e.g. 'masks:/data/huron_masks'")
        if not Path(arg).is_dir():
            raise FileNotFoundError(f"segmenter spec '{spec}': mask folder '{arg}' does not exist")
    return kind, arg


def make_segmenter(
    spec: str,
    *,
    revision: str | None = None,
    device: str | None = None,
    batch_size: int = 8,
    class_ids: Iterable[int] | str = ADE20K_TRAVERSABLE_IDS,
) -> Segmenter:
    """Build a segmenter from ``spec``: {help}."""
    kind, arg = check_segmenter_spec(spec)
    ids = parse_class_ids(class_ids)
    if kind in ("oneformer", "segformer"):
        backend = OneFormerSegmenter if kind == "oneformer" else SegFormerSegmenter
        return backend(
            arg or backend.default_model_id,
            revision=revision,
            device=device,
            batch_size=batch_size,
            class_ids=ids,
        )
    if kind == "distilled":
        # imported here: it pulls in torch and LeRobot, which the console scripts' --help does not need
        from lerobot_safernav.segmentation.floor_segmenter import DistilledSegmenter

        return DistilledSegmenter(arg, revision=revision, device=device, batch_size=batch_size)
    if kind == "masks":
        return PrecomputedMaskFolder(arg)
    return EmptyMaskSegmenter()  # "none"


make_segmenter.__doc__ = (make_segmenter.__doc__ or "").format(help=SEGMENTER_SPEC_HELP)
