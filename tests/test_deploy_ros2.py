"""ROS 2 message conversion without ROS: stand-in messages for Image, CompressedImage and Twist."""

import array
import importlib.util
import os
import signal
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from lerobot_safernav.deploy.commands import Command
from lerobot_safernav.deploy.ros2_node import (
    NodeParameters,
    image_msg_to_rgb,
    main,
    signals_recorded,
    stamp_to_seconds,
    twist_from_command,
)

RGB = np.random.default_rng(0).integers(0, 256, (4, 5, 3), dtype=np.uint8)


def raw_msg(pixels, encoding, pad=0, as_array=False):
    height, width = pixels.shape[:2]
    rows = pixels.reshape(height, -1)
    rows = np.concatenate([rows, np.zeros((height, pad), dtype=np.uint8)], axis=1)
    data = rows.tobytes()
    return SimpleNamespace(
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=rows.shape[1],
        data=array.array("B", data) if as_array else data,
    )


def test_rgb8_and_bgr8_images_with_row_padding():
    np.testing.assert_array_equal(image_msg_to_rgb(raw_msg(RGB, "rgb8")), RGB)
    np.testing.assert_array_equal(image_msg_to_rgb(raw_msg(RGB[..., ::-1].copy(), "bgr8", pad=3)), RGB)
    np.testing.assert_array_equal(
        image_msg_to_rgb(raw_msg(RGB, "rgb8", as_array=True)), RGB
    )  # rclpy's array.array


def test_alpha_and_mono_images():
    rgba = np.concatenate([RGB, np.full((4, 5, 1), 7, np.uint8)], axis=-1)
    np.testing.assert_array_equal(image_msg_to_rgb(raw_msg(rgba, "rgba8")), RGB)
    bgra = np.concatenate([RGB[..., ::-1], np.full((4, 5, 1), 7, np.uint8)], axis=-1)
    np.testing.assert_array_equal(image_msg_to_rgb(raw_msg(np.ascontiguousarray(bgra), "bgra8")), RGB)
    gray = RGB[..., 0].copy()
    out = image_msg_to_rgb(raw_msg(gray[..., None], "mono8"))
    assert out.shape == (4, 5, 3) and np.array_equal(out[..., 2], gray)


def test_bad_raw_images_are_refused():
    with pytest.raises(ValueError, match="unsupported image encoding '16UC1'"):
        image_msg_to_rgb(raw_msg(RGB, "16UC1"))
    msg = raw_msg(RGB, "rgb8")
    msg.data = msg.data[:-1]
    with pytest.raises(ValueError, match="needs step >= 15 and 60 bytes"):
        image_msg_to_rgb(msg)
    with pytest.raises(TypeError, match="neither a sensor_msgs/Image nor"):
        image_msg_to_rgb(SimpleNamespace(data=b""))


def test_compressed_png_is_exact_and_jpeg_is_close():
    big = cv2.resize(RGB, (40, 32), interpolation=cv2.INTER_NEAREST)
    ok, png = cv2.imencode(".png", big[..., ::-1])
    assert ok
    np.testing.assert_array_equal(image_msg_to_rgb(SimpleNamespace(format="png", data=png.tobytes())), big)
    smooth = np.zeros((32, 40, 3), np.uint8)
    smooth[..., 0], smooth[..., 2] = 200, 40  # a red image: channel order matters
    ok, jpg = cv2.imencode(".jpg", smooth[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    out = image_msg_to_rgb(
        SimpleNamespace(format="rgb8; jpeg compressed bgr8", data=array.array("B", jpg.tobytes()))
    )
    assert out.shape == (32, 40, 3) and np.abs(out.astype(int) - smooth).max() <= 3
    with pytest.raises(ValueError, match="could not decode a compressed image"):
        image_msg_to_rgb(SimpleNamespace(format="jpeg", data=b"not a jpeg"))


def test_twist_from_command():
    cmd = Command(0.15, -0.4, False, 3)
    assert twist_from_command(cmd) == {
        "linear": {"x": 0.15, "y": 0.0, "z": 0.0},
        "angular": {"x": 0.0, "y": 0.0, "z": -0.4},
    }

    class Vector3:
        x = y = z = None

    class Twist:
        def __init__(self):
            self.linear, self.angular = Vector3(), Vector3()

    msg = twist_from_command(cmd, Twist)
    assert (msg.linear.x, msg.linear.y, msg.angular.z, msg.angular.x) == (0.15, 0.0, -0.4, 0.0)


def test_stamp_and_parameters():
    assert stamp_to_seconds(SimpleNamespace(sec=12, nanosec=500_000_000)) == 12.5
    params = NodeParameters.from_mapping(
        {"image_topic": "/cam/image_raw/compressed", "max_w": 0.5, "goal_node": 7}
    )
    assert params.uses_compressed_images and not NodeParameters().uses_compressed_images
    config = params.navigator_config()
    assert (config.max_w, config.max_v, config.goal_node, config.radius, config.waypoint_timeout_s) == (
        0.5,
        0.2,
        7,
        None,  # unset: the policy's saved localization_radius (the Navigator resolves it)
        1.0,
    )
    with pytest.raises(ValueError, match=r"unknown node parameters \['max_speed'\]"):
        NodeParameters.from_mapping({"max_speed": 1.0})


def test_robot_preset_sets_topics_and_limits_unless_given():
    from lerobot_safernav.robots import ROBOT_PRESETS

    params = NodeParameters.from_mapping({"robot": "robomaster", "max_w": 0.5})
    preset = ROBOT_PRESETS["robomaster"]
    assert (params.image_topic, params.max_v, params.max_w) == (preset.image_topic, 0.2, 0.5)
    assert params.uses_compressed_images  # robomaster_ros publishes compressed frames
    assert NodeParameters.from_mapping({"robot": "locobot"}).image_topic == "/usb_cam/image_raw"
    with pytest.raises(
        ValueError, match=r"unknown robot 'spot'; presets: \['locobot', 'robomaster', 'turtlebot4'\]"
    ):
        NodeParameters.from_mapping({"robot": "spot"})


@pytest.mark.skipif(importlib.util.find_spec("rclpy") is not None, reason="rclpy is installed here")
def test_main_without_rclpy_says_what_is_missing():
    with pytest.raises(ImportError, match="needs rclpy"):
        main([])


def test_stop_signals_are_recorded_while_active_and_the_old_handlers_come_back():
    """The node's SIGINT / SIGTERM handling (rclpy's own is off): a signal only records its name, so the
    node can still publish its stop command."""
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with signals_recorded() as received:
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGINT)  # no KeyboardInterrupt
        assert received == ["SIGTERM", "SIGINT"]
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before
