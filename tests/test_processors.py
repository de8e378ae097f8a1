"""The navigation processors resize stored frames to each policy's input as the reference loaders do."""

import numpy as np
import pytest
import torch
from PIL import Image

from lerobot_safernav import schema
from lerobot_safernav.image_ops import RGB_RESAMPLE
from lerobot_safernav.policies.processor_navigation import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    NavigationObservationProcessorStep,
    resize_frames,
)


def stored_frame(seed=0):
    """A 128x96 frame (the default stored size) with edges, gradients and noise."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:96, 0:128]
    img = np.stack([128 + 100 * np.sin(x / 7.0), 128 + 100 * np.cos(y / 5.0), (2 * x + y) % 256], -1)
    return np.clip(img + rng.normal(0, 20, img.shape), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("size", [(64, 85), (96, 96)])  # ViNT / SAFER-Nav, NoMaD
def test_rgb_resize_follows_pils_bicubic_as_vint_and_nomad_load_frames(size):
    img = stored_frame()
    pil = np.asarray(Image.fromarray(img).resize(size[::-1], resample=RGB_RESAMPLE)) / 255.0
    frames = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255.0
    ours = resize_frames(frames, *size, "bicubic")[0].permute(1, 2, 0).numpy()
    bilinear = resize_frames(frames, *size, "bilinear")[0].permute(1, 2, 0).numpy()
    error, bilinear_error = np.abs(ours - pil), np.abs(bilinear - pil)
    assert ours.min() >= 0.0 and ours.max() <= 1.0
    # PIL rounds and clips to uint8 between its horizontal and vertical passes: a few /255 at most
    assert error.mean() < 0.5 / 255 and error.max() < 10 / 255
    assert bilinear_error.mean() > 3 * error.mean()  # what the processors did before


def test_one_stored_dataset_serves_every_policy_input():
    img, mask = stored_frame(1), np.zeros((96, 128), dtype=bool)
    mask[60:, 20:100] = True
    observation = {
        schema.IMAGE_KEY: torch.from_numpy(img),  # (H, W, 3) uint8, as a camera gives it
        schema.MASK_KEY: torch.from_numpy(schema.mask_to_image(mask)).permute(2, 0, 1).float() / 255,
    }
    mean, std = np.array(IMAGENET_MEAN), np.array(IMAGENET_STD)
    for height, width in [(64, 85), (96, 96)]:
        out = NavigationObservationProcessorStep(height, width).observation(observation)
        rgb = out[schema.IMAGE_KEY][0].permute(1, 2, 0).numpy() * std + mean
        pil = np.asarray(Image.fromarray(img).resize((width, height), resample=RGB_RESAMPLE)) / 255.0
        assert rgb.shape == (height, width, 3) and np.abs(rgb - pil).mean() < 0.5 / 255
        masks = out[schema.MASK_KEY][0, 0].numpy()
        rows, cols = (np.arange(height) * 96) // height, (np.arange(width) * 128) // width
        np.testing.assert_array_equal(masks, mask[rows[:, None], cols[None, :]].astype(np.float32))
    same = NavigationObservationProcessorStep(96, 128).observation(observation)  # stored = input: untouched
    expected = (img / 255.0 - mean) / std
    np.testing.assert_allclose(same[schema.IMAGE_KEY][0].permute(1, 2, 0).numpy(), expected, atol=1e-6)


def test_writers_store_the_size_that_covers_every_policy():
    from dataset_conversion.pipeline import FrameOptions
    from lerobot_safernav.policies.configuration_navigation import NavigationConfigMixin
    from lerobot_safernav.policies.nomad.configuration_nomad import NoMaDConfig
    from lerobot_safernav.sim.datagen import generate_dataset

    height, width = schema.DEFAULT_STORED_SIZE
    assert width / height == pytest.approx(4 / 3)  # ViNT's crop aspect: no policy needs to crop again
    assert FrameOptions().image_size == (width, height)
    assert generate_dataset.__kwdefaults__["height"] == height
    assert generate_dataset.__kwdefaults__["width"] == width
    for defaults in (NavigationConfigMixin.SETTING_DEFAULTS, NoMaDConfig.SETTING_DEFAULTS):
        config_height, config_width = defaults["image_height"], defaults["image_width"]
        assert config_height <= height and config_width <= width
