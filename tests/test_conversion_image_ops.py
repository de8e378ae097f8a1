"""ViNT's crop/resize (lerobot_safernav.image_ops) against the libraries ViNT's loader uses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
import torchvision.transforms.functional as TF
from PIL import Image

from lerobot_safernav.image_ops import (
    center_crop_box,
    center_crop_to_aspect,
    parse_size,
    resize_mask_nearest,
    resize_rgb,
)


@pytest.mark.parametrize("height,width", [(120, 200), (120, 161), (64, 85), (121, 250)])
def test_center_crop_matches_torchvision_center_crop(height, width):
    img = np.random.default_rng(0).integers(0, 256, (height, width, 3), dtype=np.uint8)
    crop_w = int(height * 4 / 3)
    expected = (
        TF.center_crop(torch.from_numpy(img).permute(2, 0, 1), [height, crop_w]).permute(1, 2, 0).numpy()
    )
    ours = center_crop_to_aspect(img)
    assert ours.shape == (height, crop_w, 3)
    np.testing.assert_array_equal(ours, expected)


def test_center_crop_keeps_frames_that_are_not_wider_than_4_3():
    assert center_crop_box(120, 160) == (0, 0, 120, 160)
    assert center_crop_box(120, 100) == (0, 0, 120, 100)
    mask = np.arange(12 * 30).reshape(12, 30)
    assert center_crop_to_aspect(mask).shape == (12, 16)
    assert center_crop_to_aspect(mask)[0, 0] == 7  # left offset round((30 - 16) / 2) = 7


def test_resize_rgb_is_pil_default_resize():
    img = np.random.default_rng(1).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    expected = np.asarray(Image.fromarray(img).resize((85, 64)))  # no filter given, as ViNT calls it
    np.testing.assert_array_equal(resize_rgb(img, (85, 64)), expected)
    assert resize_rgb(img, (160, 120)) is img


def test_resize_mask_nearest_matches_cv2_and_keeps_labels_and_dtype():
    rng = np.random.default_rng(2)
    labels = rng.integers(0, 150, (120, 160), dtype=np.int64)
    out = resize_mask_nearest(labels, (85, 64))
    assert out.shape == (64, 85) and out.dtype == np.int64
    expected = cv2.resize(labels.astype(np.int32), (85, 64), interpolation=cv2.INTER_NEAREST)
    np.testing.assert_array_equal(out, expected)
    assert set(np.unique(out)) <= set(np.unique(labels))
    binary = labels > 75
    up = resize_mask_nearest(binary, (320, 240))
    assert up.dtype == bool and up.shape == (240, 320)
    np.testing.assert_array_equal(up[::2, ::2], binary)  # exact 2x upsampling repeats each pixel


def test_parse_size():
    assert parse_size("85x64") == (85, 64)
    assert parse_size("native") is None
    with pytest.raises(ValueError, match="'85by64' must be 'native' or WIDTHxHEIGHT"):
        parse_size("85by64")
