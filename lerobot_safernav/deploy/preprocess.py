"""Live camera frames and masks -> policy inputs, by the path the training frames took.

A training frame was stored by dataset conversion (``image_ops.stored_rgb``: ViNT's 4:3 centre crop,
PIL resize to the dataset's stored size; masks ``image_ops.stored_mask``: the same crop, nearest
resize), served by LeRobot as a float (C, H, W) tensor in [0, 1], and resized to the policy's input
and normalized by the policy's processor step (``NavigationObservationProcessorStep``, antialiased
bicubic for RGB, nearest for masks). A camera frame takes those steps here with the same functions,
to the size the policy's training data were stored at (``config.stored_frame_size``), so a deployed
policy sees the pixels it was trained on. Segmentation runs on the cropped full-resolution frame,
as in conversion. (ViNT's own ``transform_images`` skips the centre crop at deployment; for a 4:3
camera that makes no difference, for others it does.)
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from lerobot_safernav import schema
from lerobot_safernav.image_ops import center_crop_to_aspect, stored_mask, stored_rgb
from lerobot_safernav.policies.processor_navigation import NavigationObservationProcessorStep


def check_rgb_frame(rgb: np.ndarray, what: str = "frame") -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"{what} must be an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
    return rgb


def single_channel_mask(mask: np.ndarray) -> np.ndarray:
    """An (H, W) mask, or (H, W, 1|3) with equal channels, as (H, W)."""
    mask = np.asarray(mask)
    if mask.ndim == 3 and mask.shape[-1] in (1, 3):
        mask = mask[..., 0]
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W) (or (H, W, 1|3) with equal channels), got shape {mask.shape}")
    return mask


def stored_observation(
    rgb: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    *,
    stored_size: tuple[int, int] = schema.DEFAULT_STORED_SIZE,
    key: str = schema.IMAGE_KEY,
) -> dict[str, Tensor]:
    """A camera frame (H, W, 3) uint8 RGB under ``key`` and its (H, W) traversability mask (nonzero =
    traversable; at the frame's size or at its 4:3 crop's) under ``observation.mask``, as a
    LeRobotDataset of the package serves a stored frame: (3, h, w) float in [0, 1] and (1, h, w) in
    {0, 1}, (h, w) = ``stored_size``. This is what the policy's LeRobot preprocessor takes."""
    height, width = stored_size
    out = {}
    if rgb is not None:
        stored = np.array(stored_rgb(check_rgb_frame(rgb), (width, height)))  # writable: PIL's are not
        # uint8 -> float / 255, as LeRobot's dataset (torchvision's to_tensor) serves frames
        out[key] = torch.from_numpy(stored).permute(2, 0, 1).contiguous().to(torch.float32).div(255)
    if mask is not None:
        binary = stored_mask(single_channel_mask(mask), (width, height))
        out[schema.MASK_KEY] = torch.from_numpy(binary.astype(np.float32))[None]
    return out


class FramePreprocessor:
    """Camera frames, masks and goal images -> network inputs of a policy: :func:`stored_observation`,
    then the policy's processor step, on ``device`` (where LeRobot's pipeline runs that step), in
    ``dtype``. ``config``: the policy's (``image_height``, ``image_width``, ``stored_frame_size``)."""

    def __init__(self, config, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32):
        self.height, self.width = int(config.image_height), int(config.image_width)
        self.stored_size = tuple(config.stored_frame_size)
        self.device, self.dtype = torch.device(device), dtype
        self.step = NavigationObservationProcessorStep(image_height=self.height, image_width=self.width)

    def crop(self, rgb: np.ndarray) -> np.ndarray:
        """The 4:3 centre crop of a camera frame: what the segmenter sees."""
        return np.ascontiguousarray(center_crop_to_aspect(check_rgb_frame(rgb)))

    def network_inputs(self, stored: dict[str, Tensor]) -> dict[str, Tensor]:
        """The processor step on stored frames (:func:`stored_observation`)."""
        moved = {k: v.to(self.device) for k, v in stored.items()}
        return {k: v.to(self.dtype) for k, v in self.step.observation(moved).items()}

    def rgb_tensor(self, rgb: np.ndarray) -> Tensor:
        """A camera frame (or its crop) -> (1, 3, height, width) ImageNet-normalized tensor."""
        stored = stored_observation(rgb, stored_size=self.stored_size)
        return self.network_inputs(stored)[schema.IMAGE_KEY]

    def mask_tensor(self, mask: np.ndarray) -> Tensor:
        """An (H, W) traversability mask (True/nonzero = traversable) at the cropped frame's size or at
        the uncropped camera frame's size -> (1, 1, height, width) in {0, 1}."""
        stored = stored_observation(mask=mask, stored_size=self.stored_size)
        return self.network_inputs(stored)[schema.MASK_KEY]

    def goal_tensors(self, images) -> Tensor:
        """Topomap node images -> (N, 3, height, width), each prepared like a live frame."""
        return torch.cat([self.rgb_tensor(img) for img in images], dim=0)
