"""Small synthetic inputs in each real on-disk format, for tests, benchmarks and offline demos.

* :func:`write_vint_trajectory` - a ViNT trajectory folder (``<i>.jpg`` + ``traj_data.pkl``);
* :func:`write_sacson_bag` - a ROS 1 bag, or a ROS 2 bag (sqlite3 or MCAP), with
  ``sensor_msgs/CompressedImage`` JPEGs (or raw ``sensor_msgs/Image``) and ``nav_msgs/Odometry``,
  written with ``rosbags`` (ROS 1 Noetic / ROS 2 Humble type stores);
* :func:`write_simulated_drive` - a bag of a simulated robot preset's drive (for the own-robot workflow);
* :func:`write_lerobot_source` - a LeRobotDataset laid out like the Hub's
  ``lerobot/berkeley_gnm_sac_son`` (``observation.images.image``, ``observation.state`` = x, y, yaw).

None of this is SAFER-Nav-schema data: these are the *inputs* the converter reads.
"""

from __future__ import annotations

import io
import math
import pickle
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from dataset_conversion.sources import SACSON_IMAGE_TOPIC, SACSON_ODOM_TOPIC, TRAJ_DATA_FILE
from lerobot_safernav.testing.tiny_models import corridor_frames


def jpeg_bytes(img: np.ndarray, quality: int = 95) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def straight_poses(
    num: int, step_m: float = 0.25, heading: float = 0.3, start=(1.0, -2.0)
) -> tuple[np.ndarray, np.ndarray]:
    """``num`` poses moving ``step_m`` per frame along ``heading`` with a slight curve."""
    yaws = heading + 0.02 * np.arange(num)
    steps = np.stack([np.cos(yaws), np.sin(yaws)], axis=1) * step_m
    positions = np.asarray(start, dtype=np.float64) + np.concatenate(
        [np.zeros((1, 2)), np.cumsum(steps[:-1], axis=0)]
    )
    return positions, yaws


def write_vint_trajectory(
    root: str | Path, name: str, frames: Sequence[np.ndarray], positions: np.ndarray, yaws: np.ndarray
) -> Path:
    """Write ``root/name/{0..T-1}.jpg`` and ``traj_data.pkl`` as ViNT's ``process_bags.py`` does."""
    folder = Path(root) / name
    folder.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(frames):
        (folder / f"{i}.jpg").write_bytes(jpeg_bytes(frame))
    with (folder / TRAJ_DATA_FILE).open("wb") as fh:
        pickle.dump({"position": np.asarray(positions), "yaw": np.asarray(yaws)}, fh)
    return folder


def write_vint_data_splits(split_dir: str | Path, train: Sequence[str], test: Sequence[str]) -> Path:
    """ViNT's ``data_splits/<name>/{train,test}/traj_names.txt``."""
    split_dir = Path(split_dir)
    for sub, names in (("train", train), ("test", test)):
        (split_dir / sub).mkdir(parents=True, exist_ok=True)
        (split_dir / sub / "traj_names.txt").write_text("".join(f"{n}\n" for n in names))
    return split_dir


def _quaternion_from_yaw(typestore, yaw: float):
    quat = typestore.types["geometry_msgs/msg/Quaternion"]
    return quat(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _bag_messages(
    typestore,
    images: Sequence[tuple[int, np.ndarray]],
    odometry: Sequence[tuple[int, float, float, float]],
    *,
    image_topic: str,
    odom_topic: str,
    corrupt_image_at: set[int],
    raw_images: bool,
    with_seq: bool,
) -> list[tuple[int, int, str, Any]]:
    """(time_ns, order, topic, message) of a recording, in record order, built with ``typestore``."""
    types = typestore.types

    def header(time_ns: int, seq: int, frame: str):
        stamp = types["builtin_interfaces/msg/Time"](
            sec=time_ns // 1_000_000_000, nanosec=time_ns % 1_000_000_000
        )
        seq_field = {"seq": seq} if with_seq else {}  # ROS 2 headers have no sequence number
        return types["std_msgs/msg/Header"](**seq_field, stamp=stamp, frame_id=frame)

    messages = []
    for k, (time_ns, rgb) in enumerate(images):
        if raw_images:
            rgb = np.ascontiguousarray(rgb)
            data = rgb[: max(1, rgb.shape[0] // 2)] if k in corrupt_image_at else rgb  # truncated data
            msg = types["sensor_msgs/msg/Image"](
                header=header(time_ns, k, "camera"),
                height=rgb.shape[0],
                width=rgb.shape[1],
                encoding="rgb8",
                is_bigendian=0,
                step=rgb.shape[1] * 3,
                data=data.reshape(-1).astype(np.uint8),
            )
        else:
            data = b"\xff\xd8 not a jpeg" if k in corrupt_image_at else jpeg_bytes(rgb)
            msg = types["sensor_msgs/msg/CompressedImage"](
                header=header(time_ns, k, "camera"), format="jpeg", data=np.frombuffer(data, dtype=np.uint8)
            )
        messages.append((time_ns, 0, image_topic, msg))
    zeros36 = np.zeros(36, dtype=np.float64)
    for k, (time_ns, x, y, yaw) in enumerate(odometry):
        pose = types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=_quaternion_from_yaw(typestore, yaw),
        )
        vec = types["geometry_msgs/msg/Vector3"]
        twist = types["geometry_msgs/msg/Twist"](
            linear=vec(x=0.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)
        )
        msg = types["nav_msgs/msg/Odometry"](
            header=header(time_ns, k, "odom"),
            child_frame_id="base_link",
            pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=zeros36),
            twist=types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=zeros36),
        )
        messages.append((time_ns, 1, odom_topic, msg))
    messages.sort(key=lambda m: (m[0], m[1]))
    return messages


def write_sacson_bag(
    path: str | Path,
    images: Sequence[tuple[int, np.ndarray]],
    odometry: Sequence[tuple[int, float, float, float]],
    *,
    image_topic: str = SACSON_IMAGE_TOPIC,
    odom_topic: str = SACSON_ODOM_TOPIC,
    corrupt_image_at: set[int] | None = None,
    raw_images: bool = False,
    ros2_storage: str | None = None,
) -> Path:
    """Write a bag: ``images`` = [(time_ns, rgb)], ``odometry`` = [(time_ns, x, y, yaw)].

    ROS 1 (``path`` a ``.bag`` file, Noetic types) unless ``ros2_storage`` is ``"sqlite3"`` or ``"mcap"``
    (``path`` the bag folder, Humble types, CDR). Images become JPEG ``CompressedImage`` messages, or
    rgb8 ``Image`` messages with ``raw_images``; ``corrupt_image_at`` (indices into ``images``) get
    garbage JPEG bytes or truncated pixel data, to exercise the unreadable-image path. A topic without
    messages gets no connection, as in a recording where it never published.
    """
    import shutil

    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ros2 = ros2_storage is not None
    typestore = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    messages = _bag_messages(
        typestore,
        images,
        odometry,
        image_topic=image_topic,
        odom_topic=odom_topic,
        corrupt_image_at=corrupt_image_at or set(),
        raw_images=raw_images,
        with_seq=not ros2,
    )
    image_type = "sensor_msgs/msg/Image" if raw_images else "sensor_msgs/msg/CompressedImage"
    if ros2:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugins = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
        if ros2_storage not in plugins:
            raise ValueError(f"ros2_storage must be one of {sorted(plugins)}, got {ros2_storage!r}")
        if path.exists():
            shutil.rmtree(path)
        writer = Writer(path, version=8, storage_plugin=plugins[ros2_storage])
        serialize = typestore.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer

        if path.exists():
            path.unlink()
        writer = Writer(path)
        serialize = typestore.serialize_ros1
    with writer:
        connections = {}
        if images:
            connections[image_topic] = writer.add_connection(image_topic, image_type, typestore=typestore)
        if odometry:
            connections[odom_topic] = writer.add_connection(
                odom_topic, "nav_msgs/msg/Odometry", typestore=typestore
            )
        for time_ns, _, topic, msg in messages:
            writer.write(connections[topic], time_ns, serialize(msg, msg.__msgtype__))
    return path


def write_simulated_drive(
    path: str | Path,
    robot: str = "turtlebot4",
    *,
    seconds: float = 120.0,
    ros2_storage: str | None = "mcap",
    seed: int = 0,
) -> tuple[Path, int]:
    """A bag of about ``seconds`` of a simulated robot driving a corridor with boxes (the simulator's
    planner expert at 0.2 m/s), on the robot preset's topics and at its published resolution: raw
    ``sensor_msgs/Image`` (or ``CompressedImage`` where the topic ends in ``/compressed``) at 4 Hz and
    ``nav_msgs/Odometry`` 10 ms after each frame. For trying the own-robot workflow offline; returns
    (the bag's path, its number of frames)."""
    from lerobot_safernav.robots import robot_preset
    from lerobot_safernav.sim.world.expert import run_expert
    from lerobot_safernav.sim.world.layouts import random_layout

    preset = robot_preset(robot)
    width, height = preset.published_resolution
    length = seconds * preset.max_v
    rollout = run_expert(
        random_layout(seed, obstacles=True, length_range=(length, length), max_turns=1),
        robot,
        rng=seed,
        height=height,
        width=width,
        max_steps=int(seconds * 4),
    )
    start = 1_700_000_000 * 10**9
    period = 250_000_000
    images = [(start + k * period, frame) for k, frame in enumerate(rollout.rgb)]
    odometry = [
        (start + k * period + 10_000_000, float(p[0]), float(p[1]), float(yaw))
        for k, (p, yaw) in enumerate(zip(rollout.positions, rollout.yaws))
    ]
    written = write_sacson_bag(
        path,
        images,
        odometry,
        image_topic=preset.image_topic,
        odom_topic=preset.odom_topic,
        raw_images=not preset.image_topic.endswith("/compressed"),
        ros2_storage=ros2_storage,
    )
    return written, len(images)


def write_lerobot_source(
    root: str | Path,
    episodes: Sequence[tuple[Sequence[np.ndarray], np.ndarray, np.ndarray]],
    *,
    fps: int,
    image_key: str = "observation.images.image",
    repo_id: str = "local/sac_son_like",
    use_videos: bool = False,
) -> Path:
    """A LeRobotDataset in the Hub copy's layout: ``image_key`` frames, ``observation.state`` =
    (x, y, yaw), ``action`` = the next position delta (2,). ``episodes`` = [(frames, positions, yaws)]."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    height, width = np.asarray(episodes[0][0][0]).shape[:2]
    features = {
        image_key: {
            "dtype": "video" if use_videos else "image",
            "shape": (height, width, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "yaw"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["dx", "dy"]},
    }
    dataset = LeRobotDataset.create(
        repo_id=repo_id, fps=fps, features=features, root=root, use_videos=use_videos, robot_type="sacson"
    )
    for frames, positions, yaws in episodes:
        deltas = np.diff(positions, axis=0, append=positions[-1:])
        for t, frame in enumerate(frames):
            dataset.add_frame(
                {
                    image_key: np.asarray(frame),
                    "observation.state": np.array(
                        [positions[t, 0], positions[t, 1], yaws[t]], dtype=np.float32
                    ),
                    "action": deltas[t].astype(np.float32),
                    "task": "Navigate to the goal.",
                }
            )
        dataset.save_episode()
    dataset.finalize()
    return Path(root)


def demo_vint_tree(
    root: str | Path,
    num_trajectories: int = 3,
    frames_per_trajectory: int = 16,
    height: int = 48,
    width: int = 64,
    seed: int = 0,
) -> Path:
    """A ViNT trajectory tree of synthetic corridor frames (for benchmarks and demos)."""
    root = Path(root)
    for k in range(num_trajectories):
        frames = corridor_frames(frames_per_trajectory, height=height, width=width, seed=seed * 1000 + k)
        positions, yaws = straight_poses(frames_per_trajectory, heading=0.1 * k)
        write_vint_trajectory(root, f"traj_{k:03d}", frames, positions, yaws)
    return root
