"""Raw SACSoN ROS 1 bags: :class:`RosBagSource`.

Read with the pure-Python ``rosbags`` library: ``/fisheye_image/compressed``
(``sensor_msgs/CompressedImage``) and ``/odometry`` (``nav_msgs/Odometry``), synchronised and
resampled as ViNT's ``process_bags.py`` does (:func:`zero_order_hold_samples`: zero-order hold at
4 Hz on bag record times; the steps alternate as the messages fall, e.g. 0.2/0.3 s, and the
manifest records them). One item per bag; episodes are named ``<bag stem>_<k>`` (k-th forward
segment) and frame keys are ``<bag stem>_<k>/<i>``, the names ``process_bags.py`` gives its output
folders.

(Named ``ros1_bags``, not ``rosbags``, so that it never shadows the ``rosbags`` library it imports.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dataset_conversion.sources.base import (
    VINT_SAMPLE_RATE_HZ,
    Issue,
    RawEpisode,
    SourceDefaults,
    SourceError,
    SourceItem,
    check_poses,
    decode_rgb,
)

SACSON_IMAGE_TOPIC = "/fisheye_image/compressed"
SACSON_ODOM_TOPIC = "/odometry"


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass
class _Sample:
    time_ns: int
    image: bytes | None  # None when the image message cannot be deserialized (see image_error)
    image_time_ns: int
    x: float
    y: float
    yaw: float
    image_error: str | None = None


def _keep_jpeg_bytes(sample: _Sample, typestore, image_type: str) -> None:
    """Replace a sample's serialized image message by its JPEG bytes; a message that does not
    deserialize makes only this frame unreadable (dropped later), not the whole bag."""
    try:
        sample.image = bytes(typestore.deserialize_ros1(sample.image, image_type).data)
    except Exception as err:  # rosbags raises struct/index/value errors for truncated messages
        sample.image, sample.image_error = None, f"unreadable image message ({type(err).__name__}: {err})"


def _sample_frame(sample: _Sample, file: str) -> np.ndarray:
    if sample.image is None:
        raise SourceError(file, sample.image_error or "unreadable image message")
    return decode_rgb(sample.image, file)


def _odometry_pose(msg, ang_offset: float) -> tuple[float, float, float]:
    pose = msg.pose.pose
    q = pose.orientation
    return float(pose.position.x), float(pose.position.y), quaternion_to_yaw(q.x, q.y, q.z, q.w) + ang_offset


def zero_order_hold_samples(
    messages, image_topic: str, odom_topic: str, rate_hz: float, start_ns: int, decode_odom
):
    """ViNT's synchronisation: walk messages in record-time order keeping the latest image and
    odometry; whenever ``rate`` has elapsed since the last sample (and both exist), emit the pair.

    ``messages`` yields (topic, time_ns, payload); ``decode_odom(payload) -> (x, y, yaw)``. Times
    are compared in integer nanoseconds so a 4 Hz grid of messages is sampled without drift.
    """
    period_ns = int(round(1e9 / rate_hz))
    last_ns = start_ns
    image = image_ns = odom = None
    samples: list[_Sample] = []
    for topic, time_ns, payload in messages:
        if topic == image_topic:
            image, image_ns = payload, time_ns
        elif topic == odom_topic:
            odom = payload
        if time_ns - last_ns >= period_ns and image is not None and odom is not None:
            x, y, yaw = decode_odom(odom)
            samples.append(_Sample(time_ns=time_ns, image=image, image_time_ns=image_ns, x=x, y=y, yaw=yaw))
            last_ns = time_ns
    return samples


@dataclass
class RosBagSource(SourceDefaults):
    """Raw ROS 1 bags (``.bag``), one item per bag; every forward-motion segment becomes an episode."""

    paths: list[str]
    image_topic: str = SACSON_IMAGE_TOPIC
    odom_topic: str = SACSON_ODOM_TOPIC
    rate_hz: float = VINT_SAMPLE_RATE_HZ
    ang_offset: float = 0.0
    kind: str = "rosbag1"

    @property
    def output_fps(self) -> int:
        """The dataset's frame rate is the sampling rate (LeRobot stores an integer fps)."""
        if abs(self.rate_hz - round(self.rate_hz)) > 1e-9 or self.rate_hz <= 0:
            raise ValueError(
                f"sample rate {self.rate_hz} Hz must be a positive integer (a LeRobotDataset's fps is an int)"
            )
        return int(round(self.rate_hz))

    def bag_files(self) -> list[Path]:
        files: list[Path] = []
        for raw in self.paths:
            path = Path(raw)
            if path.is_dir():
                files.extend(sorted(path.rglob("*.bag")))
            elif path.is_file():
                files.append(path)
            else:
                raise FileNotFoundError(f"bag path '{path}' does not exist")
        return files

    def list_items(self) -> list[SourceItem]:
        files = self.bag_files()
        if not files:
            raise FileNotFoundError(f"no .bag files under {self.paths}")
        by_name: dict[str, Path] = {}
        for path in files:
            if path.stem in by_name and by_name[path.stem] != path:
                raise ValueError(
                    f"two bags share the name '{path.stem}': {by_name[path.stem]} and {path}; episode names must be unique"
                )
            by_name[path.stem] = path
        return [SourceItem(name=name, path=str(by_name[name])) for name in sorted(by_name)]

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "format": "ROS 1 bags (rosbags)",
            "paths": [str(p) for p in self.paths],
            "image_topic": self.image_topic,
            "odom_topic": self.odom_topic,
            "rate_hz": self.rate_hz,
            "ang_offset": self.ang_offset,
            "synchronisation": "zero-order hold on record time (ViNT process_bags)",
        }

    def _read_samples(self, bag: Path) -> list[_Sample]:
        from rosbags.rosbag1 import Reader
        from rosbags.typesys import Stores, get_typestore

        typestore = get_typestore(Stores.ROS1_NOETIC)
        try:
            with Reader(bag) as reader:
                topics = {c.topic: c for c in reader.connections}
                for topic in (self.image_topic, self.odom_topic):
                    if topic not in topics:
                        raise SourceError(bag, f"topic '{topic}' not in bag (has {sorted(topics)})")
                odom_type = topics[self.odom_topic].msgtype
                image_type = topics[self.image_topic].msgtype
                wanted = [c for c in reader.connections if c.topic in (self.image_topic, self.odom_topic)]

                def payloads():
                    for conn, time_ns, raw in reader.messages(connections=wanted):
                        yield conn.topic, time_ns, bytes(raw)

                def decode_odom(raw: bytes):
                    return _odometry_pose(typestore.deserialize_ros1(raw, odom_type), self.ang_offset)

                samples = zero_order_hold_samples(
                    payloads(),
                    self.image_topic,
                    self.odom_topic,
                    self.rate_hz,
                    reader.start_time,
                    decode_odom,
                )
                for sample in samples:  # keep only the JPEG bytes of the sampled images
                    _keep_jpeg_bytes(sample, typestore, image_type)
        except SourceError:
            raise
        except Exception as err:  # rosbags raises ReaderError, struct errors... for damaged bags
            raise SourceError(bag, f"unreadable bag ({type(err).__name__}: {err})") from err
        if not samples:
            raise SourceError(
                bag, f"no synchronised {self.image_topic} + {self.odom_topic} samples at {self.rate_hz} Hz"
            )
        return samples

    def load(self, item: SourceItem) -> tuple[list[RawEpisode], list[Issue]]:
        bag = Path(item.path)
        samples = self._read_samples(bag)
        positions = np.array([[s.x, s.y] for s in samples], dtype=np.float64)
        yaws = np.array([s.yaw for s in samples], dtype=np.float64)
        check_poses(positions, yaws, f"{bag}@{self.odom_topic}")
        files = [f"{bag}@{self.image_topic}:{s.image_time_ns}" for s in samples]
        episode = RawEpisode(
            name=item.name,
            positions=positions,
            yaws=yaws,
            frame_files=files,
            mask_keys=[],
            read_frame=lambda i: _sample_frame(samples[i], files[i]),
            source_file=str(bag),
            timestamps_s=np.array(
                [(s.image_time_ns - samples[0].image_time_ns) / 1e9 for s in samples]
            ),  # the frames' times
            numbered_segments=True,
        )
        return [episode], []
