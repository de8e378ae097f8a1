"""safernav-topomap: node selection, the folder it writes from a bag, an image folder or a dataset
episode, and a replay of the recording over that map reaching its last node; the robot presets'
camera crops."""

import json
import math

import numpy as np
import pytest
from image_match_policy import ImageMatchPolicy, calibrated_scale
from PIL import Image
from test_conversion_bags import BASE_NS, X0, Y0, YAW0, write_bag

from lerobot_safernav.deploy import navigation
from lerobot_safernav.deploy.commands import NavigatorConfig
from lerobot_safernav.deploy.recordings import read_bag_recording
from lerobot_safernav.deploy.replay import replay
from lerobot_safernav.deploy.topomap import CONTACT_SHEET_FILE, METADATA_FILE, main
from lerobot_safernav.image_ops import center_crop_to_aspect
from lerobot_safernav.robots import ROBOT_PRESETS
from lerobot_safernav.testing.synthetic import write_sacson_bag

NS, MS = 1_700_000_000 * 10**9, 1_000_000
SPEED = 0.4  # m/s along x


def test_nodes_every_second_and_every_metre():
    times = np.arange(14) * 0.25  # 0 .. 3.25 s
    assert navigation.topomap_node_indices(times, every_s=1.0) == [0, 4, 8, 12, 13]
    assert navigation.topomap_node_indices(times, every_s=1.0, include_last=False) == [0, 4, 8, 12]
    # stop-and-go: 0.1 m per frame, then standing still for 3 frames, then 0.3 m per frame
    x = np.array([0.0, 0.1, 0.2, 0.3, 0.3, 0.3, 0.3, 0.6, 0.9, 1.2])
    positions = np.stack([x, np.zeros_like(x)], axis=1)
    assert navigation.topomap_node_indices(times[:10], positions, every_m=0.3) == [0, 3, 7, 8, 9]
    with pytest.raises(ValueError, match="exactly one of every_s"):
        navigation.topomap_node_indices(times, every_s=1.0, every_m=1.0)
    with pytest.raises(ValueError, match="needs a \\(T, 2\\) position per frame"):
        navigation.topomap_node_indices(times, every_m=1.0)


def frame(i: int) -> np.ndarray:
    """A frame whose wall pattern drifts with i: a low-frequency stripe pattern shifted by half a period
    over the 120 images, so the image difference grows with the frames between two images."""
    x = np.arange(64)
    wall = 127 + 100 * np.cos(2 * np.pi * x / 64 - np.pi * i / 120)
    img = np.empty((48, 64, 3), dtype=np.uint8)
    img[:24] = wall.astype(np.uint8)[None, :, None]
    img[24:] = (90, 90, 90)
    return img


@pytest.fixture(scope="module")
def ros2_bag(tmp_path_factory):
    """12 s of driving forward at 0.4 m/s, images at 10 Hz, odometry at 10 Hz, as a ROS 2 MCAP bag."""
    n = 120
    images = [(NS + 100 * MS * i, frame(i)) for i in range(n)]
    odometry = [(NS + 50 * MS + 100 * MS * i, SPEED * (0.05 + 0.1 * i), 0.0, 0.0) for i in range(n)]
    return write_sacson_bag(tmp_path_factory.mktemp("bag") / "drive", images, odometry, ros2_storage="mcap")


def test_topomap_from_a_ros2_bag(ros2_bag, tmp_path, capsys):
    out = tmp_path / "topomap"
    assert main([str(out), "--bag", str(ros2_bag)]) == 0
    assert "nodes from 47 frames" in capsys.readouterr().out  # the 4 Hz samples of 12 s
    recording = read_bag_recording(ros2_bag, "/fisheye_image/compressed", "/odometry")
    meta = json.loads((out / METADATA_FILE).read_text())
    nodes = [n["frame"] for n in meta["nodes"]]
    times = [n["time_s"] for n in meta["nodes"]]
    assert nodes[0] == 0 and nodes[-1] == len(recording.frames) - 1 and meta["rule"] == {"every_s": 1.0}
    gaps = np.diff(times)
    assert np.all(gaps[:-1] >= 1.0 - 1e-6) and np.all(gaps < 1.0 + 0.3 + 1e-6)  # frames 0.2/0.3 s apart
    topomap = navigation.Topomap.from_folder(out)
    assert len(topomap) == len(nodes) == 13  # 0, 1, ..., 11 s and the last frame (11.5 s)
    for node, index in enumerate(nodes):
        assert np.array_equal(topomap[node], recording.frames[index])
    with Image.open(out / CONTACT_SHEET_FILE) as sheet:
        assert sheet.size[0] >= 6 * 150 and sheet.size[1] > 3 * 100  # 13 nodes: 3 rows of 6
    # every metre of odometry instead: 0.4 m/s -> a node every ~2.5 s
    by_metre = tmp_path / "by_metre"
    main([str(by_metre), "--bag", str(ros2_bag), "--every-m", "1.0"])
    path_m = [n["path_m"] for n in json.loads((by_metre / METADATA_FILE).read_text())["nodes"]]
    assert np.all(np.diff(path_m)[:-1] >= 1.0 - 1e-6) and np.all(np.diff(path_m) < 1.0 + 0.13)
    # an existing map is not overwritten silently; with --overwrite no old node survives
    with pytest.raises(SystemExit) as stop:
        main([str(out), "--bag", str(ros2_bag), "--every-s", "3"])
    assert (
        stop.value.code == 2
        and "already holds a topomap (13 nodes); pass --overwrite" in capsys.readouterr().err
    )
    main([str(out), "--bag", str(ros2_bag), "--every-s", "3", "--overwrite"])
    assert (
        len(navigation.Topomap.from_folder(out))
        == len(json.loads((out / METADATA_FILE).read_text())["nodes"])
        == 5
    )


def test_replay_of_the_recording_reaches_the_last_node(ros2_bag, tmp_path):
    """The map built from a bag, loaded as the Navigator loads it, and the bag's own frames replayed:
    with image-difference distances the robot localizes along the map to its last node."""
    main([str(tmp_path / "map"), "--bag", str(ros2_bag)])
    topomap = navigation.Topomap.from_folder(tmp_path / "map")
    recording = read_bag_recording(ros2_bag, "/fisheye_image/compressed", "/odometry")
    policy = ImageMatchPolicy(calibrated_scale(topomap, frames_between_nodes=4.0))
    result = replay(policy, recording, topomap, tmp_path / "replay", config=NavigatorConfig(), draw=False)
    nodes = [c.closest_node for c in result.commands if c.stepped]
    assert nodes[-1] == len(topomap) - 1 and result.commands[-1].reached_goal
    assert all(b >= a for a, b in zip(nodes, nodes[1:]))  # never localizes backwards on a forward drive


def test_a_corrupt_frame_is_skipped_and_a_reverse_stretch_makes_no_node(tmp_path, capsys):
    """Issue 22 item 10, on the conversion tests' recording (forward 0-4 s, reverse 4-6 s, forward
    again, image 7 a garbage JPEG): the topomap warns about that frame and skips it, as the conversion
    does; no node comes from the reverse stretch or the drive back over it, and path_m is the route's."""
    bag = write_bag(tmp_path / "rec.bag", corrupt_image_at={7})
    out = tmp_path / "map"
    assert main([str(out), "--bag", str(bag)]) == 0
    captured = capsys.readouterr()
    [warning] = captured.err.splitlines()
    assert warning.startswith(
        f"safernav-topomap: warning: {bag}@/fisheye_image/compressed:{BASE_NS + 700 * MS}: unreadable image"
    ) and warning.endswith("; frame skipped")
    # 39 samples at 4 Hz less the corrupt one (k=3); samples k=17..31 (odometry at 4.25..7.75 s) reverse
    # or drive back to the 1.58 m of sample 16, which sample 32 reaches again
    assert "nodes from 38 frames, 15 off the route forward left out" in captured.out
    meta = json.loads((out / METADATA_FILE).read_text())
    assert meta["off_route_frames"] == [[15, 29]] and len(meta["unreadable_frames_skipped"]) == 1
    frames = [n["frame"] for n in meta["nodes"]]
    assert not any(15 <= f <= 29 for f in frames) and frames[-1] == 37
    along = [
        (n["pose"][0] - X0) * math.cos(YAW0) + (n["pose"][1] - Y0) * math.sin(YAW0) for n in meta["nodes"]
    ]
    assert np.all(np.diff(along) > 0.05)  # every node further along the route than the one before
    path_m = [n["path_m"] for n in meta["nodes"]]
    np.testing.assert_allclose(path_m, np.array(along) - along[0], atol=1e-4)  # 2.2 m, not the 3.8 driven


def test_image_folder_needs_poses_for_metres(tmp_path, capsys):
    folder = tmp_path / "traj"
    folder.mkdir()
    for i in range(9):
        Image.fromarray(frame(i)).save(folder / f"{i}.png")
    main([str(tmp_path / "map"), "--images", str(folder), "--fps", "2", "--every-s", "2"])
    assert [n["frame"] for n in json.loads((tmp_path / "map" / METADATA_FILE).read_text())["nodes"]] == [
        0,
        4,
        8,
    ]
    with pytest.raises(SystemExit):
        main([str(tmp_path / "m2"), "--images", str(folder), "--every-m", "1"])
    err = capsys.readouterr().err
    assert "--every-m needs odometry poses, which this recording lacks" in err and err.count("\n") == 1


@pytest.mark.parametrize("robot, kept_width", [("robomaster", 480), ("turtlebot4", 266), ("locobot", 320)])
def test_presets_crop_their_published_frames_to_4_by_3_around_the_centre(robot, kept_width):
    preset = ROBOT_PRESETS[robot]
    width, height = preset.published_resolution
    columns = np.arange(width) % 256
    image = np.broadcast_to(columns[None, :, None], (height, width, 3)).astype(np.uint8)
    cropped = center_crop_to_aspect(image)
    assert cropped.shape == (height, kept_width, 3) and preset.crop_box()[3] == kept_width
    left = preset.crop_box()[1]
    assert left == round((width - kept_width) / 2) and cropped[0, 0, 0] == columns[left]
    assert math.isclose(kept_width / height, 4 / 3, rel_tol=0.01)
