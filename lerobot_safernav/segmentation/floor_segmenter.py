"""A small floor segmenter distilled from a dataset's own masks, fast enough for a CPU robot.

The paper labels floor with OneFormer on a laptop GPU; on a small CPU an architecture-sized OneFormer,
and even SegFormer-B0, is too slow for the 4 Hz control loop (``bench/bench_deploy.py
--full-size-segmenters`` times them; ``results/deploy/``). SAFER-Nav needs only the binary
traversability mask at the policy's 64x85 input, so a small network trained on the (RGB, teacher mask)
pairs a converted dataset already holds (``safernav-distill-segmenter``, :mod:`distillation`) can
stand in for the teacher.

* :class:`FloorSegmenterNet`: torchvision's LR-ASPP MobileNetV3-Large (randomly initialized, one
  output channel: the traversable logit) at a fixed input size, with ``huggingface_hub``'s
  ``PyTorchModelHubMixin``, so a trained one is a Hub-compatible folder (``config.json`` +
  ``model.safetensors``) that ``from_pretrained`` loads by path or Hub id and ``push_to_hub`` uploads.
* :class:`DistilledSegmenter`: the :class:`~lerobot_safernav.segmentation.base.Segmenter` backend
  (``--segmenter distilled:PATH_OR_HUB_ID``) the conversion, the ``Navigator``, the replay, the ROS 2
  node and the simulator benchmark use. It resizes each frame to the network's input size, as the
  network was trained, and the logit map back to the frame's size.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from huggingface_hub import PyTorchModelHubMixin

from lerobot_safernav.segmentation.base import SegmentationError
from lerobot_safernav.segmentation.distilled import DistilledBackend, DistilledNet

METRICS_FILE = "distillation.json"  # the held-out report, written next to the weights


class FloorSegmenterNet(
    DistilledNet,
    PyTorchModelHubMixin,
    library_name="lerobot-safernav",
    tags=["robotics", "navigation", "traversability", "semantic-segmentation", "safernav"],
):
    """RGB in [0, 1] (B, 3, H, W) at any size -> traversable logits (B, 1, H, W) at that size.

    ``input_height`` x ``input_width`` is the size the network runs at (the frames are resized to it);
    ``teacher`` records the mask source it was distilled from (the dataset's ``mask_source``)."""

    folder_kind = "distilled segmenter"
    command = "safernav-distill-segmenter"

    def __init__(
        self,
        input_height: int = 64,
        input_width: int = 85,
        architecture: str = "lraspp_mobilenet_v3_large",
        teacher: dict | None = None,
    ) -> None:
        super().__init__(input_height, input_width, architecture, teacher)


class DistilledSegmenter(DistilledBackend):
    """The Segmenter backend of a :class:`FloorSegmenterNet` folder or Hub id."""

    net_class = FloorSegmenterNet

    def traversable_masks(
        self, images: Sequence[np.ndarray], keys: Sequence[str] | None = None
    ) -> list[np.ndarray]:
        return self._per_frame(images, lambda rgb: self.model(rgb)[:, 0] > 0)

    def semantic_maps(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        raise SegmentationError(
            f"{self.model_id} is a distilled floor segmenter: it predicts traversability only, no ADE20K "
            "classes (use traversable_masks)"
        )

    def provenance(self) -> dict[str, Any]:
        teacher = self.model.teacher or {}
        return {
            **super().provenance(),
            "class_ids": None,
            "label_space": "binary traversability distilled from "
            + str(teacher.get("backend", "an unrecorded teacher")),
            "teacher": teacher,
        }


def read_distillation_report(folder: str | Path) -> dict | None:
    """The held-out report saved with a distilled segmenter (None when absent)."""
    path = Path(folder) / METRICS_FILE
    return json.loads(path.read_text()) if path.is_file() else None
