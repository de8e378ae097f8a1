"""The two storage formats of the schema: PNG in parquet and lossless H.264 video give the policies
the same windows (masks bit-exact, RGB within the 2/255 of the RGB -> YUV rounding)."""

import numpy as np
import pytest
import torch

from dataset_conversion.readback import read_frames
from lerobot_safernav import schema
from lerobot_safernav.policies.vint.configuration_vint import ViNTConfig


def test_unknown_storage_is_refused_with_the_choices():
    with pytest.raises(schema.SchemaError, match=r"storage 'mp4' is not one of \['image', 'video'\]"):
        schema.dataset_features(64, 85, 0.05, storage="mp4")


def test_video_dataset_records_video_keys_with_the_lossless_encoder(sim_dataset_video):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/safernav_test", root=sim_dataset_video)
    assert sorted(meta.video_keys) == [schema.IMAGE_KEY, schema.MASK_KEY]
    info = meta.features[schema.IMAGE_KEY]["info"]
    assert (info["video.codec"], info["video.pix_fmt"], info["video.crf"]) == ("h264", "yuv444p", 0)
    schema.validate_dataset_features(meta.features)
    assert schema.mask_source_of(meta.features)["backend"] == "simulator"


def test_video_frames_equal_png_frames(sim_dataset, sim_dataset_video):
    png, video = read_frames(sim_dataset), read_frames(sim_dataset_video)
    for key in ("episode_index", "frame_index", "index", "timestamp", schema.POSE_KEY, schema.ACTION_KEY):
        np.testing.assert_array_equal(video[key], png[key])
    np.testing.assert_array_equal(video["traversable"], png["traversable"])
    assert 0.0 < png["traversable"].mean() < 1.0  # the masks hold both classes, so exactness means something
    error = np.abs(video["rgb"].astype(int) - png["rgb"].astype(int))
    assert error.max() <= 2, error.max()


def as_float(x: torch.Tensor) -> torch.Tensor:
    return x.float() / 255 if x.dtype == torch.uint8 else x.float()


def test_policy_windows_from_video_equal_png_windows(sim_dataset, sim_dataset_video):
    """What lerobot-train hands the policy (the 26-frame window, uint8 as make_dataset asks)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    window = [i / schema.DEFAULT_FPS for i in ViNTConfig().window_delta_indices()]
    deltas = {schema.IMAGE_KEY: window, schema.MASK_KEY: window}
    png, video = (
        LeRobotDataset("local/safernav_test", root=root, delta_timestamps=deltas, return_uint8=True)
        for root in (sim_dataset, sim_dataset_video)
    )
    assert len(png) == len(video)
    for i in sorted({0, 3, len(png) // 2, len(png) - 1}):
        a, b = png[i], video[i]
        assert a[schema.IMAGE_KEY].shape == b[schema.IMAGE_KEY].shape == (len(window), 3, 64, 85)
        for key in (schema.IMAGE_KEY, schema.MASK_KEY):
            assert a[f"{key}_is_pad"].tolist() == b[f"{key}_is_pad"].tolist()

        masks_a, masks_b = as_float(a[schema.MASK_KEY]) > 0.5, as_float(b[schema.MASK_KEY]) > 0.5
        assert bool((masks_a == masks_b).all())
        rgb_error = (as_float(a[schema.IMAGE_KEY]) - as_float(b[schema.IMAGE_KEY])).abs().max().item()
        assert rgb_error <= 2 / 255 + 1e-6
