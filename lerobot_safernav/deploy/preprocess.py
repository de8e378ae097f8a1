"""Live camera frames and masks -> policy inputs, exactly as the training data were made.

Training frames went through dataset conversion: ViNT's centre crop to 4:3, segmentation of the
*cropped full-resolution* frame, then PIL resize of the RGB (ViNT's filter) and nearest resize of
the mask to 85x64, then the policy processor's ImageNet normalization and mask binarization. The
runtime repeats those steps with the same functions (``image_ops`` and ``processor_navigation``),
so a deployed policy sees the pixels it was trained on. (ViNT's own ``transform_images`` skips the
centre crop at deployment; for a 4:3 camera that makes no difference, for others it does.)
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from lerobot_safernav import schema
from lerobot_safernav.image_ops import center_crop_to_aspect, resize_mask_nearest, resize_rgb
from lerobot_safernav.policies.processor_navigation import NavigationObservationProcessorStep


def check_rgb_frame(rgb: np.ndarray, what: str = "frame") -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"{what} must be an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
    return rgb


class FramePreprocessor:
    """Crop, resize and normalize RGB frames and masks for a policy with input ``height`` x ``width``."""

    def __init__(
        self,
        height: int = schema.DEFAULT_IMAGE_SIZE[0],
        width: int = schema.DEFAULT_IMAGE_SIZE[1],
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ):
        self.height, self.width = int(height), int(width)
        self.device, self.dtype = torch.device(device), dtype
        self.step = NavigationObservationProcessorStep(image_height=self.height, image_width=self.width)

    def crop(self, rgb: np.ndarray) -> np.ndarray:
        """The 4:3 centre crop of a camera frame: what the segmenter sees."""
        return np.ascontiguousarray(center_crop_to_aspect(check_rgb_frame(rgb)))

    def rgb_tensor(self, cropped_rgb: np.ndarray) -> Tensor:
        """Cropped (H, W, 3) uint8 frame -> (1, 3, height, width) ImageNet-normalized tensor."""
        small = resize_rgb(cropped_rgb, (self.width, self.height))
        frame = torch.from_numpy(np.array(small))  # a copy: PIL's arrays are read-only
        out = self.step.observation({schema.IMAGE_KEY: frame})
        return out[schema.IMAGE_KEY].to(self.device, self.dtype)

    def mask_tensor(self, mask: np.ndarray, cropped_shape: tuple[int, int]) -> Tensor:
        """An (H, W) traversability mask (True/nonzero = traversable) at the cropped frame's size or at
        the uncropped camera frame's size -> (1, 1, height, width) in {0, 1}."""
        mask = np.asarray(mask)
        if mask.ndim == 3 and mask.shape[-1] in (1, 3):
            mask = mask[..., 0]
        if mask.ndim != 2:
            raise ValueError(
                f"mask must be (H, W) (or (H, W, 1|3) with equal channels), got shape {mask.shape}"
            )
        if mask.shape != tuple(cropped_shape):
            mask = center_crop_to_aspect(mask)
        binary = resize_mask_nearest(mask != 0, (self.width, self.height))
        as_image = torch.from_numpy(binary.astype(np.float32))[None]  # (1, H, W): values in {0, 1}
        out = self.step.observation({schema.MASK_KEY: as_image})
        return out[schema.MASK_KEY].to(self.device, self.dtype)

    def goal_tensors(self, images) -> Tensor:
        """Topomap node images -> (N, 3, height, width), each prepared like a live frame."""
        return torch.cat([self.rgb_tensor(self.crop(img)) for img in images], dim=0)
