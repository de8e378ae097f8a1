"""Raw SACSoN ROS 1 bags (written with rosbags) -> SAFER-Nav LeRobotDataset.

The bag's timeline is built so that ViNT's 4 Hz zero-order-hold sampling and its forward-motion
cut can be derived by hand (see ``expected_samples``): images at 0.0, 0.1, ... s, odometry at
0.05, 0.15, ... s, the robot drives forward for 4 s, backwards for 2 s, forward again for 4 s.
The 39 samples move forward over k=1..16 and k=24..39; ViNT's filter_backwards keeps k=1..15
(not the frame its last forward step reaches) and k=24..37 (the recording's last two frames go).
``b_corrupt.bag`` has one garbage JPEG (sample k=3 of its first forward segment): only that frame
is lost, and the 12 frames after it are an episode of their own.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from tiny_segmenters import one_torch_thread, tiny_oneformer_dir  # noqa: F401 (fixture)

from dataset_conversion.convert import RunOptions, SegmenterOptions, format_summary, run_conversion
from dataset_conversion.pipeline import FrameOptions
from dataset_conversion.readback import frames_equal, read_frames
from dataset_conversion.sources import (
    RosBagSource,
    SourceError,
    forward_segments,
    vint_filter_backwards,
    zero_order_hold_samples,
)
from dataset_conversion.sources.ros_bags import bags_kind, find_bags, list_topics
from lerobot_safernav import schema
from lerobot_safernav.segmentation.base import traversable_from_semantic
from lerobot_safernav.segmentation.hf import OneFormerSegmenter
from lerobot_safernav.testing.synthetic import write_sacson_bag
from lerobot_safernav.testing.tiny_models import corridor_frames

BASE_NS = 1_700_000_000 * 10**9
SPEED, YAW0, YAW_RATE, X0, Y0 = 0.4, 0.5, 0.02, 2.0, -1.0
MS = 1_000_000


def arc_length(t: float) -> float:
    """Forward 0..4 s, backwards 4..6 s, forward from 6 s, at SPEED m/s."""
    if t < 4:
        return SPEED * t
    if t < 6:
        return SPEED * 4 - SPEED * (t - 4)
    return SPEED * 2 + SPEED * (t - 6)


def pose_at(t: float) -> tuple[float, float, float]:
    s = arc_length(t)
    return X0 + s * math.cos(YAW0), Y0 + s * math.sin(YAW0), YAW0 + YAW_RATE * t


def image(i: int) -> np.ndarray:
    """A corridor frame whose top-left 16x16 block encodes the message index i."""
    frame = corridor_frames(1, height=48, width=64, seed=i)[0]
    frame[:16, :16] = (2 * i + 20, 128, 128)
    return frame


def write_bag(
    path,
    duration_s: float = 10.0,
    *,
    with_odometry: bool = True,
    corrupt_image_at=None,
    ros2_storage=None,
    raw_images=False,
):
    images = [(BASE_NS + 100 * MS * i, image(i)) for i in range(int(round(duration_s * 10)))]
    odometry = [
        (BASE_NS + 50 * MS + 100 * MS * i, *pose_at(0.05 + 0.1 * i))
        for i in range(int(round(duration_s * 10)))
    ]
    return write_sacson_bag(
        path,
        images,
        odometry if with_odometry else [],
        corrupt_image_at=corrupt_image_at,
        ros2_storage=ros2_storage,
        raw_images=raw_images,
    )


def expected_samples(num_samples: int = 39) -> list[tuple[int, float]]:
    """Sample k = 1.. fires at t = 0.25 k (a message exists there): for odd k it is an odometry
    message, so the image is the one 0.05 s earlier; for even k it is an image, and the odometry
    is 0.05 s older. Image index = floor(2.5 k); returns (image index, odometry time) per sample."""
    out = []
    for k in range(1, num_samples + 1):
        t = 0.25 * k
        out.append((math.floor(2.5 * k), t if k % 2 else t - 0.05))
    return out


def test_zero_order_hold_matches_the_hand_derivation():
    messages = sorted(
        [("/img", 100 * MS * i, i) for i in range(100)]
        + [("/odom", 50 * MS + 100 * MS * i, 0.05 + 0.1 * i) for i in range(100)],
        key=lambda m: m[1],
    )
    samples = zero_order_hold_samples(messages, "/img", "/odom", 4.0, 0, decode_odom=lambda t: (t, 0.0, 0.0))
    assert [(s.image, round(s.x, 6)) for s in samples] == [(i, round(t, 6)) for i, t in expected_samples()]


def vint_rule_transcribed(positions: np.ndarray, yaws: np.ndarray, eps: float = 1e-5) -> list[list[int]]:
    """The frames ViNT's ``process_data_utils.filter_backwards`` (default slacks) keeps, as its loop
    does it: walk steps i = 1..T-1; a forward step opens a trajectory with frame i-1 or, once open,
    appends frame i-1 - except at the last step, which closes it without appending; a step that is
    not forward closes an open trajectory. A trajectory opened at the last step is never closed."""
    kept, current = [], None
    last = len(positions) - 1
    for i in range(1, len(positions)):
        dx, dy = positions[i] - positions[i - 1]
        forward = not (dx * math.cos(yaws[i - 1]) + dy * math.sin(yaws[i - 1]) < eps)
        if forward:
            if current is None:
                current = [i - 1]
            elif i == last:
                kept.append(current)
            else:
                current.append(i - 1)
        elif current is not None:
            kept.append(current)
            current = None
    return kept


def frames_of(spans: list[tuple[int, int]]) -> list[list[int]]:
    return [list(range(start, stop)) for start, stop in spans]


def test_forward_segments_cut_like_vint_filter_backwards():
    """Raw bags are cut exactly as ViNT's filter_backwards cuts (one frame fewer at the end of each
    forward run, the recording's last two frames dropped); trajectories keep their whole forward runs."""
    x = np.array([0, 1, 2, 2, 1, 0, 1, 2, 3, 3.000001, 4], dtype=float)  # stop, back, forward, a 1e-6 m step
    positions = np.stack([x, np.zeros_like(x)], 1)
    yaws = np.zeros(len(x))
    assert frames_of(vint_filter_backwards(positions, yaws)) == [[0, 1], [5, 6, 7]]
    assert vint_rule_transcribed(positions, yaws) == [[0, 1], [5, 6, 7]]
    assert forward_segments(positions, yaws) == [(0, 3), (5, 9), (9, 11)]  # the project's forward runs
    # heading matters: moving +x while facing -x is backwards
    assert vint_filter_backwards(positions[:3], np.full(3, math.pi)) == []
    assert forward_segments(positions[:3], np.full(3, math.pi)) == []
    # ViNT's cut of an already cut (all-forward) trajectory drops 2 more frames; the project's none
    straight = np.stack([np.arange(8.0), np.zeros(8)], 1)
    assert frames_of(vint_filter_backwards(straight, np.zeros(8))) == [list(range(6))]
    assert forward_segments(straight, np.zeros(8)) == [(0, 8)]


def test_vint_cut_equals_the_transcribed_rule_on_many_trajectories():
    rng = np.random.default_rng(0)
    cases = 0
    for length in [0, 1, 2, 3, 4, 5, 8, 13, 30]:
        for _ in range(40):
            # steps forward, backwards, standing still or sideways, with a heading that turns
            yaws = np.cumsum(rng.normal(0, 0.3, length))
            kind = rng.choice(4, size=length, p=[0.55, 0.2, 0.15, 0.1])
            along = np.select([kind == 0, kind == 1, kind == 2], [0.2, -0.2, 0.0], 1e-6)
            steps = along[:, None] * np.stack([np.cos(yaws), np.sin(yaws)], 1)
            positions = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, 0)])[:length]
            assert frames_of(vint_filter_backwards(positions, yaws)) == vint_rule_transcribed(positions, yaws)
            cases += 1
    assert cases == 360


def write_recordings(folder, ros2_storage=None):
    """The four recordings of the tests, as ROS 1 ``<name>.bag`` files or ROS 2 ``<name>/`` bag folders."""
    suffix = "" if ros2_storage else ".bag"
    write_bag(folder / f"a_drive{suffix}", ros2_storage=ros2_storage)
    # image 7 is sample k=3, in segment 0
    write_bag(folder / f"b_corrupt{suffix}", corrupt_image_at={7}, ros2_storage=ros2_storage)
    write_bag(folder / f"c_no_odom{suffix}", duration_s=2.0, with_odometry=False, ros2_storage=ros2_storage)
    # 7 samples: shorter than one training sample
    write_bag(folder / f"d_short{suffix}", duration_s=2.0, ros2_storage=ros2_storage)
    return folder


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    return write_recordings(tmp_path_factory.mktemp("bags"))


def convert_bags(paths, out, model):
    options = RunOptions(
        output=out,
        segmenter=SegmenterOptions(spec=f"oneformer:{model}", device="cpu", batch_size=8),
        frames=FrameOptions(image_size=None),
        val_fraction=0.0,
    )
    return run_conversion(RosBagSource(paths=[str(p) for p in paths]), options)


@pytest.fixture(scope="module")
def converted(bags, tmp_path_factory):
    out = tmp_path_factory.mktemp("bag_out") / "dataset"
    model = tiny_oneformer_dir(tmp_path_factory)
    manifest = convert_bags([bags], out, model)
    return out, manifest, read_frames(out), model


def test_bag_segments_frames_and_poses(converted):
    out, manifest, frames, _ = converted
    episodes = [(ep["name"], ep["num_frames"]) for rec in manifest["items"] for ep in rec["episodes"]]
    # a_drive: ViNT's cut keeps samples k=1..15 and k=24..37; b_corrupt loses sample k=3 (image 7)
    # alone, which splits its first segment into k=1..2 (too short) and k=4..15
    assert episodes == [("a_drive_0", 15), ("a_drive_1", 14), ("b_corrupt_0_part1", 12), ("b_corrupt_1", 14)]
    info = json.loads((out / "meta/info.json").read_text())
    assert info["total_frames"] == 55 and info["fps"] == 4
    samples = expected_samples()
    for e, ks in enumerate([range(1, 16), range(24, 38), range(4, 16), range(24, 38)]):
        rows = frames["episode_index"] == e
        expected_pose = np.array([pose_at(samples[k - 1][1]) for k in ks])
        np.testing.assert_allclose(frames["pose"][rows], expected_pose, atol=1e-5)
        codes = frames["rgb"][rows][:, 4, 4, 0].astype(int)  # the block that encodes the image index
        np.testing.assert_allclose(codes, [2 * samples[k - 1][0] + 20 for k in ks], atol=1.5)
        actions = schema.future_waypoints(expected_pose[:, :2], expected_pose[:, 2]).reshape(len(ks), -1)
        np.testing.assert_allclose(frames["action"][rows], actions, atol=1e-4)


def test_bag_metric_spacing_is_the_measured_forward_step(converted):
    out, manifest, frames, _ = converted
    steps = np.concatenate(
        [
            np.linalg.norm(np.diff(frames["pose"][frames["episode_index"] == e][:, :2], axis=0), axis=1)
            for e in range(4)
        ]
    )
    recorded = json.loads((out / "meta/info.json").read_text())["features"][schema.POSE_KEY]["info"][
        "metric_waypoint_spacing"
    ]
    assert recorded == pytest.approx(steps.mean(), rel=1e-5)
    assert recorded == pytest.approx(0.1, abs=0.005)  # 0.4 m/s at 4 Hz, samples 0.2 / 0.3 s apart
    assert (
        manifest["metric_waypoint_spacing"]["mode"] == "auto"
        and manifest["metric_waypoint_spacing"]["steps"] == 51
    )


def test_bag_masks_follow_the_class_rule(converted, bags):
    _, manifest, frames, model = converted
    segmenter = OneFormerSegmenter(str(model), device="cpu", batch_size=8)
    source = RosBagSource(paths=[str(bags / "a_drive.bag")])
    trajectory = source.load(source.list_items()[0])[0][0]  # all 39 samples; the first episode is 0..14
    assert trajectory.num_frames == 39
    decoded = [trajectory.read_frame(i) for i in range(15)]
    semantic = [m for s in range(0, 15, 8) for m in segmenter.semantic_maps(decoded[s : s + 8])]
    expected = np.stack([traversable_from_semantic(m) for m in semantic])
    np.testing.assert_array_equal(frames["traversable"][frames["episode_index"] == 0], expected)


def test_bag_problems_are_in_the_summary(converted, bags):
    _, manifest, _, _ = converted
    issues = {(i["item"], i["file"]): i["reason"] for i in manifest["issues"]}
    corrupt_file = f"{bags / 'b_corrupt.bag'}@/fisheye_image/compressed:{BASE_NS + 700 * MS}"
    assert issues[("b_corrupt", corrupt_file)].startswith("unreadable image")
    assert issues[("c_no_odom", str(bags / "c_no_odom.bag"))] == (
        "topic '/odometry' not in bag (has ['/fisheye_image/compressed'])"
    )
    short = [reason for (item, _), reason in issues.items() if item == "d_short"]
    assert short == ["too short: 5 frames, a training sample needs 11 (context 5 + current 1 + horizon 5)"]
    assert [r["status"] for r in manifest["items"]] == ["converted", "converted", "skipped", "skipped"]


def test_one_unreadable_frame_loses_only_that_frame_and_is_counted(converted, bags):
    """Item 6: the corrupt JPEG costs 1 frame (plus the 2 frames before it, too short to train on),
    not its whole 15-frame segment, and the summary and manifest say so per input; the frames ViNT's
    filter_backwards leaves out at the ends of forward runs are counted apart from the backward ones."""
    _, manifest, _, _ = converted
    tallies = {r["name"]: r["frames"] for r in manifest["items"]}
    assert tallies["a_drive"] == {
        "input": 39,
        "kept": 29,
        "dropped": {"backward_or_stationary": 7, "forward_run_end": 3},
    }
    assert tallies["b_corrupt"] == {
        "input": 39,
        "kept": 26,
        "dropped": {"backward_or_stationary": 7, "forward_run_end": 3, "unreadable_image": 1, "too_short": 2},
    }
    assert tallies["c_no_odom"] is None  # failed as a whole: its issue says why
    assert tallies["d_short"] == {"input": 7, "kept": 0, "dropped": {"forward_run_end": 2, "too_short": 5}}
    assert manifest["totals"]["input_frames"] == 85
    assert manifest["totals"]["dropped_frames"] == {
        "backward_or_stationary": 14,
        "forward_run_end": 8,
        "unreadable_image": 1,
        "too_short": 7,
    }
    too_short = [
        i for i in manifest["issues"] if i["item"] == "b_corrupt" and i["reason"].startswith("too short")
    ]
    assert [i["file"] for i in too_short] == [
        f"{bags / 'b_corrupt.bag'} (episode b_corrupt_0_part0: frames 0..1)"
    ]
    summary = format_summary(manifest)
    assert (
        "frames dropped: 30 of 85 input frames (14 backward/stationary, 8 at forward-run ends (ViNT's "
        "filter_backwards), 1 unreadable image, 7 in pieces too short"
    ) in summary
    assert (
        "  - b_corrupt: kept 26 of 39 frames; dropped 7 backward/stationary, 3 at forward-run ends (ViNT's "
        "filter_backwards), 1 unreadable image, 2 in pieces too short for a training sample"
    ) in summary
    assert "  - c_no_odom: not read (see the issues)" in summary


def recorded_bag_kind(out, manifest) -> str:
    """The source kind of a conversion, the same in the returned manifest, the dataset's
    ``meta/safernav_conversion.json`` and its card."""
    kind = manifest["source"]["kind"]
    assert json.loads((out / "meta/safernav_conversion.json").read_text())["source"]["kind"] == kind
    assert f'"kind": "{kind}"' in (out / "README.md").read_text()
    return kind


def test_ros1_bags_are_recorded_as_rosbag1(converted):
    out, manifest, _, _ = converted
    assert recorded_bag_kind(out, manifest) == "rosbag1"
    assert (
        "SAFER-Nav training data converted from 4 ROS 1 bags (2 converted, 2 skipped)"
        in (out / "README.md").read_text()
    )


def test_bags_kind_names_the_generation_of_the_bags(bags, tmp_path):
    ros2 = write_bag(tmp_path / "rec", duration_s=2.0, ros2_storage="sqlite3")
    assert bags_kind(find_bags([str(bags)])) == "rosbag1"
    assert bags_kind([ros2]) == "rosbag2"
    assert bags_kind([bags / "a_drive.bag", ros2]) == "rosbag"
    assert RosBagSource(paths=[str(ros2)]).describe()["kind"] == "rosbag2"
    assert RosBagSource(paths=[]).describe()["kind"] == RosBagSource.kind == "rosbag"


def test_bag_time_spacing_is_recorded(converted):
    """ViNT's zero-order hold fires every 0.25 s, but takes the latest image (0.1 s apart): the
    frames are 0.2 / 0.3 s apart, and the manifest says so."""
    _, manifest, _, _ = converted
    spacing = manifest["time_spacing"]
    assert spacing["target_s"] == 0.25 and spacing["steps"] == 51
    assert spacing["min_step_s"] == pytest.approx(0.2) and spacing["max_step_s"] == pytest.approx(0.3)
    assert spacing["max_abs_deviation_s"] == pytest.approx(0.05)
    assert abs(spacing["mean_s"] - 0.25) < 0.01


def _episode_summary(manifest):
    return (
        [(ep["name"], ep["num_frames"]) for rec in manifest["items"] for ep in rec["episodes"]],
        {r["name"]: r["frames"] for r in manifest["items"]},
        sorted((i["item"], i["reason"]) for i in manifest["issues"]),
    )


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_ros2_bags_convert_to_the_dataset_of_the_same_recording_as_ros1(storage, converted, tmp_path_factory):
    """The same four recordings as ROS 2 bag folders: the same frames, poses, labels, episodes, drops
    and issues (the corrupt JPEG included) as the ROS 1 bags."""
    _, ros1_manifest, ros1_frames, model = converted
    folder = write_recordings(tmp_path_factory.mktemp(f"ros2_{storage}"), ros2_storage=storage)
    assert (folder / "a_drive" / "metadata.yaml").is_file()
    assert list((folder / "a_drive").glob("*.mcap" if storage == "mcap" else "*.db3"))
    out = tmp_path_factory.mktemp(f"ros2_{storage}_out") / "dataset"
    manifest = convert_bags([folder], out, model)
    assert recorded_bag_kind(out, manifest) == "rosbag2"
    assert (
        "SAFER-Nav training data converted from 4 ROS 2 bags (2 converted, 2 skipped)"
        in (out / "README.md").read_text()
    )
    assert frames_equal(read_frames(out), ros1_frames) == []
    assert _episode_summary(manifest) == _episode_summary(ros1_manifest)
    corrupt = [i["file"] for i in manifest["issues"] if i["reason"].startswith("unreadable image")]
    assert corrupt == [f"{folder / 'b_corrupt'}@/fisheye_image/compressed:{BASE_NS + 700 * MS}"]


def test_raw_image_messages_keep_their_exact_pixels(tmp_path):
    """sensor_msgs/Image (rgb8) in a ROS 2 bag: no JPEG in between, so the index code is exact; a
    message with truncated pixel data is one unreadable frame."""
    bag = write_bag(tmp_path / "raw", ros2_storage="mcap", raw_images=True, corrupt_image_at={7})
    source = RosBagSource(paths=[str(bag / "raw.mcap")])  # a storage file names its bag folder
    assert [it.name for it in source.list_items()] == ["raw"]
    episode = source.load(source.list_items()[0])[0][0]
    samples = expected_samples()
    codes = [int(episode.read_frame(i)[4, 4, 0]) for i in range(episode.num_frames) if i != 2]
    assert codes == [2 * samples[k][0] + 20 for k in range(episode.num_frames) if k != 2]
    with pytest.raises(SourceError, match=r"unreadable image message .*needs step >= 192 and 9216 bytes"):
        episode.read_frame(2)  # sample k=3 is image 7


def test_list_topics_gives_type_count_and_rate(bags, tmp_path, capsys):
    from dataset_conversion.cli import main

    ros2 = write_bag(tmp_path / "rec", duration_s=5.0, ros2_storage="sqlite3")
    for path in (bags / "a_drive.bag", ros2):
        topics = list_topics(path)
        assert [(t["topic"], t["type"], t["count"]) for t in topics] == [
            ("/fisheye_image/compressed", "sensor_msgs/msg/CompressedImage", 100 if path.suffix else 50),
            ("/odometry", "nav_msgs/msg/Odometry", 100 if path.suffix else 50),
        ]
        assert all(t["rate_hz"] == pytest.approx(10.0, rel=0.02) for t in topics)
    assert main(["bags", "--list-topics", str(ros2)]) == 0
    printed = capsys.readouterr().out
    assert "/odometry" in printed and "nav_msgs/msg/Odometry" in printed and "50 msgs" in printed
    with pytest.raises(SystemExit) as stop:
        main(["bags", "--list-topics", str(tmp_path / "none")])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.count("\n") == 1 and "does not exist" in err
    (tmp_path / "no_bags").mkdir()
    with pytest.raises(SystemExit) as stop:
        main(["bags", "--list-topics", str(tmp_path / "no_bags")])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.startswith(
        f"safernav-convert: error: no ROS 1 .bag files or ROS 2 bag folders under {tmp_path / 'no_bags'}"
    )


def test_list_topics_rate_is_over_each_topics_own_messages(tmp_path):
    """Images at 15 Hz over 0..1.93 s, odometry at 30 Hz over 0.5..2.47 s: dividing by the bag's
    2.47 s would give about 12.2 and 24.3 Hz."""
    images = [(BASE_NS + i * 10**9 // 15, image(i)) for i in range(30)]
    odometry = [(BASE_NS + 5 * 10**8 + i * 10**9 // 30, *pose_at(i / 30)) for i in range(60)]
    bag = write_sacson_bag(tmp_path / "rates.bag", images, odometry)
    rates = {t["topic"]: t["rate_hz"] for t in list_topics(bag)}
    assert rates["/fisheye_image/compressed"] == pytest.approx(15.0, rel=1e-6)
    assert rates["/odometry"] == pytest.approx(30.0, rel=1e-6)


def test_a_robot_preset_bag_converts_with_its_topics_crop_and_robot_type(tmp_path_factory, capsys):
    """A simulated TurtleBot4 drive (raw 320x200 sensor_msgs/Image on the preset's topics) through the
    command line with --robot: ViNT's 4:3 centre crop (266x200) resized to the stored 128x96, robot type
    recorded."""
    from dataset_conversion.cli import main
    from lerobot_safernav.deploy.recordings import read_bag_recording
    from lerobot_safernav.image_ops import center_crop_to_aspect, resize_rgb
    from lerobot_safernav.robots import ROBOT_PRESETS

    tmp = tmp_path_factory.mktemp("preset")
    model = tiny_oneformer_dir(tmp_path_factory)
    assert main(["sim-bag", str(tmp / "rec"), "--robot", "turtlebot4", "--seconds", "5"]) == 0
    convert = ["bags", str(tmp / "rec"), "--robot", "turtlebot4", "-o", str(tmp / "data")]
    assert main([*convert, "--segmenter", f"oneformer:{model}", "--val-fraction", "0"]) == 0
    info = json.loads((tmp / "data" / "meta" / "info.json").read_text())
    assert info["robot_type"] == "turtlebot4"
    assert info["features"][schema.POSE_KEY]["info"]["metric_waypoint_spacing"] == pytest.approx(
        0.05, rel=0.05
    )
    preset = ROBOT_PRESETS["turtlebot4"]
    recording = read_bag_recording(tmp / "rec", preset.image_topic, preset.odom_topic)
    assert recording.frames[0].shape == (200, 320, 3)
    frames = read_frames(tmp / "data")
    expected = resize_rgb(center_crop_to_aspect(recording.frames[0]), schema.DEFAULT_STORED_SIZE[::-1])
    assert center_crop_to_aspect(recording.frames[0]).shape == (200, 266, 3)
    np.testing.assert_array_equal(frames["rgb"][0], expected)
    # the same bag without --robot looks for HuRoN's topics and says which ones the bag has
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        main(["bags", str(tmp / "rec"), "-o", str(tmp / "wrong"), "--segmenter", f"oneformer:{model}"])
    assert stop.value.code == 2
    assert (
        "topic '/fisheye_image/compressed' not in bag (has ['/camera/color/image_raw', '/odom'])"
        in capsys.readouterr().err
    )
