"""An existing LeRobotDataset in the Hub copy's layout (lerobot/berkeley_gnm_sac_son) -> SAFER-Nav.

The source has ``observation.images.image`` frames and ``observation.state`` = (x, y, yaw) at
8 Hz; the converter resamples to 4 Hz, adds masks from a tiny OneFormer and the action labels.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from tiny_segmenters import one_torch_thread, tiny_oneformer_dir  # noqa: F401 (fixture)

from dataset_conversion.convert import RunOptions, SegmenterOptions, run_conversion
from dataset_conversion.pipeline import FrameOptions
from dataset_conversion.readback import read_frames
from dataset_conversion.sources import FieldSpec, LeRobotDatasetSource, fixed_grid_indices
from lerobot_safernav import schema
from lerobot_safernav.image_ops import resize_mask_nearest, resize_rgb
from lerobot_safernav.segmentation.base import traversable_from_semantic
from lerobot_safernav.segmentation.hf import OneFormerSegmenter
from lerobot_safernav.testing.synthetic import straight_poses, write_lerobot_source
from lerobot_safernav.testing.tiny_models import corridor_frames

SOURCE_FPS = 8
LENGTHS = [22, 26, 24, 12]  # episode 2 gets a NaN pose, episode 3 is too short after resampling


def _episodes(height=48, width=64):
    episodes = []
    for e, num in enumerate(LENGTHS):
        positions, yaws = straight_poses(num, step_m=0.125, heading=0.3 * e)
        if e == 2:
            positions[7, 0] = np.nan
        episodes.append((corridor_frames(num, height=height, width=width, seed=100 + e), positions, yaws))
    return episodes


@pytest.fixture(scope="module")
def source_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot_src") / "sac_son"
    episodes = _episodes()
    write_lerobot_source(root, episodes, fps=SOURCE_FPS)
    return root, episodes


@pytest.fixture(scope="module")
def converted(source_root, tmp_path_factory):
    root, _ = source_root
    model = tiny_oneformer_dir(tmp_path_factory)
    out = tmp_path_factory.mktemp("lerobot_out") / "dataset"
    source = LeRobotDatasetSource(
        repo_id="local/sac_son_like",
        root=str(root),
        image_key="observation.images.image",
        position_field="observation.state[0:2]",
        yaw_field="observation.state[2]",
    )
    options = RunOptions(
        output=out,
        segmenter=SegmenterOptions(spec=f"oneformer:{model}", device="cpu", batch_size=8),
        frames=FrameOptions(batch_size=8),
        val_fraction=0.0,
    )
    return out, run_conversion(source, options), read_frames(out), model


def test_fixed_grid_resampling():
    t = np.arange(22) / 8
    np.testing.assert_array_equal(fixed_grid_indices(t, 4.0), np.arange(0, 22, 2))
    t10 = np.arange(11) / 10  # 10 Hz -> 4 Hz: 0.25 and 0.75 are exact ties, which take the earlier frame
    np.testing.assert_array_equal(fixed_grid_indices(t10, 4.0), [0, 2, 5, 7, 10])
    # 15 Hz: nearest to 3.75 k frames (the tie at 7.5 takes 7); the old zero-order hold took 3 for 0.25 s
    np.testing.assert_array_equal(fixed_grid_indices(np.arange(16) / 15, 4.0), [0, 4, 7, 11, 15])
    jittered = np.arange(11) / 10 + np.array([0, 0, 0.04, 0, 0, 0, 0, 0, 0, 0, 0])  # frame 2 late: 0.24 s
    assert fixed_grid_indices(jittered, 4.0)[1] == 2
    late = np.arange(11) / 10 + np.array(
        [0, 0, 0, -0.04, 0, 0, 0, 0, 0, 0, 0]
    )  # frame 3 early: 0.26 s is nearer
    assert fixed_grid_indices(late, 4.0)[1] == 3


def test_field_spec_parsing():
    assert FieldSpec.parse("observation.state[0:2]") == FieldSpec("observation.state", 0, 2)
    assert FieldSpec.parse("observation.yaw") == FieldSpec("observation.yaw")
    assert FieldSpec.parse("observation.state[2]").select(np.arange(6).reshape(2, 3)).tolist() == [[2], [5]]
    with pytest.raises(ValueError, match="must look like KEY, KEY"):
        FieldSpec.parse("state[a]")


def test_resampled_frames_masks_and_labels(converted, source_root):
    out, manifest, frames, model = converted
    _, episodes = source_root
    info = json.loads((out / "meta/info.json").read_text())
    assert [ep["num_frames"] for rec in manifest["items"] for ep in rec["episodes"]] == [11, 13]
    assert info["total_frames"] == 24 and info["fps"] == 4
    segmenter = OneFormerSegmenter(str(model), device="cpu", batch_size=8)
    for e in range(2):
        src_frames, positions, yaws = episodes[e]
        picks = np.arange(0, LENGTHS[e], 2)
        rows = frames["episode_index"] == e
        np.testing.assert_allclose(
            frames["pose"][rows], np.column_stack([positions[picks], yaws[picks]]), atol=1e-6
        )
        # the source stored PNGs (lossless), so the frames the segmenter saw are exactly these
        picked = [src_frames[i] for i in picks]
        np.testing.assert_array_equal(
            frames["rgb"][rows], np.stack([resize_rgb(f, schema.DEFAULT_STORED_SIZE[::-1]) for f in picked])
        )
        semantic = [m for s in range(0, len(picked), 8) for m in segmenter.semantic_maps(picked[s : s + 8])]
        expected = np.stack(
            [
                resize_mask_nearest(traversable_from_semantic(m), schema.DEFAULT_STORED_SIZE[::-1])
                for m in semantic
            ]
        )
        np.testing.assert_array_equal(frames["traversable"][rows], expected)
    spacing = info["features"][schema.POSE_KEY]["info"]["metric_waypoint_spacing"]
    assert spacing == pytest.approx(
        0.25, rel=1e-4
    )  # 0.125 m per source frame (float32), every other frame kept


def test_bad_episodes_are_in_the_summary(converted, source_root):
    _, manifest, _, _ = converted
    root, _ = source_root
    issues = {i["item"]: i for i in manifest["issues"]}
    assert set(issues) == {"episode_000002", "episode_000003"}
    data_file = str(root / "data/chunk-000/file-000.parquet")
    assert issues["episode_000002"]["file"] == f"{data_file} (episode 2)"
    assert issues["episode_000002"]["reason"].startswith(
        "non-finite pose at frame 7: position [nan, "
    )  # source row
    assert issues["episode_000003"]["reason"].startswith("too short: 6 frames, a training sample needs 11")


def test_wrong_keys_name_the_key_and_the_alternatives(source_root):
    root, _ = source_root
    bad_image = LeRobotDatasetSource(repo_id="local/x", root=str(root), image_key="observation.images.front")
    with pytest.raises(
        ValueError,
        match=r"image key 'observation.images.front' is not an image/video feature \(image features: \['observation.images.image'\]\)",
    ):
        bad_image.prepare()
    bad_pose = LeRobotDatasetSource(
        repo_id="local/x", root=str(root), position_field="observation.state[2:4]"
    )
    with pytest.raises(ValueError, match=r"field 'observation.state\[2:4\]' selects 2 of 3 values"):
        bad_pose.prepare()
    missing = LeRobotDatasetSource(repo_id="local/x", root=str(root), yaw_field="observation.yaw[0]")
    with pytest.raises(ValueError, match="pose field 'observation.yaw' not in the dataset's features"):
        missing.prepare()


def test_video_source_as_on_the_hub(tmp_path):
    """The Hub copy stores its camera as AV1 video; frames are decoded with LeRobot's decoder."""
    root = tmp_path / "video_src"
    frames, positions, yaws = _episodes(height=64, width=64)[1]  # 26 frames at 8 Hz
    write_lerobot_source(root, [(frames[:24], positions[:24], yaws[:24])], fps=SOURCE_FPS, use_videos=True)
    source = LeRobotDatasetSource(repo_id="local/v", root=str(root))
    manifest = run_conversion(
        source,
        RunOptions(
            output=tmp_path / "out",
            segmenter=SegmenterOptions(spec="none"),
            frames=FrameOptions(image_size=None),
            val_fraction=0.0,
        ),
    )
    out = read_frames(tmp_path / "out")
    assert manifest["totals"]["frames"] == 12
    # lossy video: close to the source frames (centre-cropped 64x64 -> 64x64, no resize)
    err = np.abs(out["rgb"].astype(int) - np.stack([frames[i] for i in range(0, 24, 2)]).astype(int)).mean()
    assert err < 12, err
    np.testing.assert_allclose(out["pose"][:, :2], positions[0:24:2], atol=1e-6)
