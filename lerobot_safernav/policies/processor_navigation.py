"""Pre- and post-processing pipelines of the navigation policies (``safernav``, ``vint``, ``gnm``, ``nomad``).

RGB frames (``observation.image`` and, at inference, ``observation.goal_image``) are normalized with
ImageNet's mean and std, as ViNT's training and deployment code does regardless of the dataset; masks
are binarized and never mean/std normalized. Both are resized to the policy's input size when they
come at another size (datasets store 128x96, ``schema.DEFAULT_STORED_SIZE``, for every policy): RGB
with antialiased bicubic, the filter of PIL's ``Image.resize`` that ViNT's and NoMaD's loaders use
(torch's antialiased bicubic follows PIL's; within 1/255 on average, a few /255 where PIL clips between
its two passes, against bilinear's 2/255: ``tests/test_processors.py``), masks nearest, so mask
boundaries stay sharp. Stored frames are already ViNT's 4:3 crop, so no crop is needed here.
Waypoints need no step: datasets store them in metres, and the policy converts to its internal
units with ``metric_waypoint_spacing``.

The step is registered with LeRobot's ``ProcessorStepRegistry`` when ``lerobot_safernav`` is
imported, so a saved pipeline loads in a fresh process; it keeps its first registered name,
``safernav_observation_processor``, which saved pipelines of both policies reference.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry, make_policy_processor_pipelines
from lerobot.processor.factory import make_default_policy_processor_steps
from torch import Tensor
from torch.nn import functional as F

from lerobot_safernav import schema

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def as_float_chw(image: Tensor) -> Tensor:
    """uint8 or float, (..., C, H, W) or a single (H, W, C) frame -> float in [0, 1], channels first."""
    if image.dim() == 3 and image.shape[-1] in (1, 3) and image.shape[0] not in (1, 3):
        image = image.permute(2, 0, 1)
    if image.dtype == torch.uint8:
        return image.float() / 255.0
    return image.float()


def resize_frames(frames: Tensor, height: int, width: int, mode: str) -> Tensor:
    """Resize (..., C, H, W) to (height, width); a no-op at the right size. "bicubic" (for RGB in
    [0, 1]) is clamped to [0, 1], as PIL's uint8 result is."""
    if frames.shape[-2:] == (height, width):
        return frames
    lead = frames.shape[:-3]
    flat = frames.reshape(-1, *frames.shape[-3:])
    kwargs = {"align_corners": False, "antialias": True} if mode in ("bilinear", "bicubic") else {}
    resized = F.interpolate(flat, size=(height, width), mode=mode, **kwargs)
    if mode == "bicubic":
        resized = resized.clamp(0.0, 1.0)
    return resized.reshape(*lead, *resized.shape[-3:])


def imagenet_normalize(frames: Tensor) -> Tensor:
    mean = torch.tensor(IMAGENET_MEAN, device=frames.device, dtype=frames.dtype).reshape(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=frames.device, dtype=frames.dtype).reshape(3, 1, 1)
    return (frames - mean) / std


def binarize_mask(mask: Tensor) -> Tensor:
    """(..., C, H, W) mask image in [0, 1] (C = 1 or 3, equal channels) -> (..., 1, H, W) in {0, 1}."""
    return (mask[..., :1, :, :] > 0.5).float()


@ProcessorStepRegistry.register(name="safernav_observation_processor")
@dataclass
class NavigationObservationProcessorStep(ObservationProcessorStep):
    """ImageNet-normalize RGB, binarize masks, resize both to the policy's input size.

    Accepts a single unbatched frame (C, H, W) or (H, W, C), batched frames (B, C, H, W) and
    training windows (B, T, C, H, W).
    """

    image_height: int = schema.DEFAULT_IMAGE_SIZE[0]
    image_width: int = schema.DEFAULT_IMAGE_SIZE[1]
    rgb_keys: tuple[str, ...] = (schema.IMAGE_KEY, schema.GOAL_IMAGE_KEY)
    mask_key: str = schema.MASK_KEY

    def _batched(self, value: Tensor) -> Tensor:
        frames = as_float_chw(value)
        return frames[None] if frames.dim() == 3 else frames

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        observation = dict(observation)
        for key in self.rgb_keys:
            if key in observation:
                frames = resize_frames(
                    self._batched(observation[key]), self.image_height, self.image_width, "bicubic"
                )
                observation[key] = imagenet_normalize(frames)
        if self.mask_key in observation:
            masks = binarize_mask(self._batched(observation[self.mask_key]))
            observation[self.mask_key] = resize_frames(masks, self.image_height, self.image_width, "nearest")
        return observation

    def get_config(self) -> dict[str, Any]:
        return {
            "image_height": self.image_height,
            "image_width": self.image_width,
            "rgb_keys": list(self.rgb_keys),
            "mask_key": self.mask_key,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        observation = features.get(PipelineFeatureType.OBSERVATION, {})
        for key in (*self.rgb_keys, self.mask_key):
            if key in observation:
                channels = 1 if key == self.mask_key else 3
                observation[key] = PolicyFeature(
                    type=observation[key].type, shape=(channels, self.image_height, self.image_width)
                )
        return features


def make_navigation_pre_post_processors(config, dataset_stats=None):
    """Shared by ``safernav``, ``vint``, ``gnm`` and ``nomad``: LeRobot's default steps (rename, batch,
    device, normalizer / unnormalizer, CPU) with the observation step after them.

    The normalizer pair uses the config's ``normalization_mapping`` (IDENTITY: RGB gets ImageNet's
    statistics in the observation step, masks stay binary, waypoints are scaled inside the policy).
    It is there because ``lerobot-train`` overrides ``normalizer_processor`` / ``unnormalizer_processor``
    by name whenever it loads saved pipelines (``--resume``, ``--policy.path``), and ``lerobot-eval``
    overrides ``rename_observations_processor``: a pipeline without those steps cannot be resumed."""
    steps = make_default_policy_processor_steps(config, dataset_stats)
    observation = NavigationObservationProcessorStep(
        image_height=config.image_height, image_width=config.image_width
    )
    pre = [steps.rename_observations, steps.add_batch_dim, steps.to_device, steps.normalize, observation]
    post = [steps.unnormalize, steps.to_cpu]
    return make_policy_processor_pipelines(input_steps=pre, output_steps=post)
