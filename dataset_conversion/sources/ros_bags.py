"""Raw ROS bags, ROS 1 (``.bag``) and ROS 2 (a folder with ``metadata.yaml`` and sqlite3 ``.db3`` or
``.mcap`` storage): :class:`RosBagSource`.

One code path for both generations: ``rosbags``' ``AnyReader`` (pure Python, no ROS install) reads
the image topic (``sensor_msgs/CompressedImage`` JPEG/PNG, or raw ``sensor_msgs/Image`` in rgb8, bgr8,
rgba8, bgra8, mono8) and the odometry topic (``nav_msgs/Odometry``), synchronised and resampled as
ViNT's ``process_bags.py`` does (:func:`zero_order_hold_samples`: zero-order hold at 4 Hz on bag
record times; the steps alternate as the messages fall, e.g. 0.2/0.3 s, and the manifest records
them), then cut as its ``filter_backwards`` cuts (:func:`~dataset_conversion.sources.base.vint_filter_backwards`).
One item per bag; episodes are named ``<bag name>_<k>`` (k-th forward segment; the name is a
ROS 1 bag's stem or a ROS 2 bag's folder) and frame keys are ``<bag name>_<k>/<i>``, the names
``process_bags.py`` gives its output folders. :func:`list_topics` says what a bag holds.

(Named ``ros_bags``, not ``rosbags``, so that it never shadows the ``rosbags`` library it imports.)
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
from lerobot_safernav.image_ops import message_bytes, raw_image_to_rgb

SACSON_IMAGE_TOPIC = "/fisheye_image/compressed"
SACSON_ODOM_TOPIC = "/odometry"


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


ROS2_METADATA_FILE = "metadata.yaml"


@dataclass
class _Sample:
    time_ns: int
    # The serialized message until sampled, then the compressed bytes (CompressedImage) or the RGB
    # array (raw Image); None when the message cannot be decoded (see image_error).
    image: bytes | np.ndarray | None
    image_time_ns: int
    x: float
    y: float
    yaw: float
    image_error: str | None = None


def _keep_image(sample: _Sample, deserialize, image_type: str) -> None:
    """Replace a sample's serialized image message by what its frame is decoded from; a message that
    does not deserialize makes only this frame unreadable (dropped later), not the whole bag."""
    try:
        msg = deserialize(sample.image, image_type)
        sample.image = raw_image_to_rgb(msg) if hasattr(msg, "encoding") else bytes(message_bytes(msg.data))
    except Exception as err:  # rosbags raises struct/index/value errors for truncated messages
        sample.image, sample.image_error = None, f"unreadable image message ({type(err).__name__}: {err})"


def _sample_frame(sample: _Sample, file: str) -> np.ndarray:
    if sample.image is None:
        raise SourceError(file, sample.image_error or "unreadable image message", "unreadable_image")
    if isinstance(sample.image, np.ndarray):
        return sample.image
    return decode_rgb(sample.image, file)


def is_ros2_bag(path: Path) -> bool:
    return path.is_dir() and (path / ROS2_METADATA_FILE).is_file()


def bag_name(path: Path) -> str:
    """A ROS 1 bag's file stem, a ROS 2 bag's folder name."""
    return path.name if is_ros2_bag(path) else path.stem


def bags_kind(bags: list[Path]) -> str:
    """``rosbag1`` when every bag is a ROS 1 ``.bag``, ``rosbag2`` when every bag is a ROS 2 folder,
    ``rosbag`` (:attr:`RosBagSource.kind`) for a mix or no bag."""
    generations = {2 if is_ros2_bag(bag) else 1 for bag in bags}
    return f"rosbag{generations.pop()}" if len(generations) == 1 else "rosbag"


def find_bags(paths: list[str]) -> list[Path]:
    """The bags named by ``paths``: ROS 1 ``.bag`` files, ROS 2 bag folders (their ``metadata.yaml``,
    ``.db3`` or ``.mcap`` files name the folder too), and every bag under other folders."""
    files: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if is_ros2_bag(path) or (path.is_file() and path.suffix == ".bag"):
            files.append(path)
        elif path.is_file() and (path.suffix in (".db3", ".mcap") or path.name == ROS2_METADATA_FILE):
            if not is_ros2_bag(path.parent):
                raise SourceError(
                    path,
                    f"a ROS 2 bag is the folder holding {ROS2_METADATA_FILE}, and {path.parent} has none",
                )
            files.append(path.parent)
        elif path.is_dir():
            ros2 = sorted(m.parent for m in path.rglob(ROS2_METADATA_FILE))
            files.extend(ros2)
            files.extend(p for p in sorted(path.rglob("*.bag")) if p.is_file())
        elif path.exists():
            raise SourceError(path, "not a bag: expected a ROS 1 .bag file or a ROS 2 bag folder")
        else:
            raise FileNotFoundError(f"bag path '{path}' does not exist")
    return files


def open_bag(path: Path):
    """``rosbags``' reader for either generation; ROS 2 types missing from a bag come from Humble's store."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    return AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))


def _topic_rate_hz(count: int, first_ns: int | None, last_ns: int | None) -> float:
    """Messages per second over the topic's own span: (count - 1) intervals from its first to its last
    message (the bag's duration would also count the time before and after the topic's messages)."""
    if count < 2 or first_ns is None or last_ns is None or last_ns <= first_ns:
        return 0.0
    return (count - 1) * 1e9 / (last_ns - first_ns)


def list_topics(path: Path) -> list[dict[str, Any]]:
    """What a bag holds, per topic: message type, count and mean rate over the topic's own messages
    (read once to get their record times)."""
    try:
        with open_bag(path) as reader:
            entries: dict[str, dict[str, Any]] = {}
            for conn in reader.connections:
                entries.setdefault(
                    conn.topic,
                    {"topic": conn.topic, "type": conn.msgtype, "count": 0, "first": None, "last": None},
                )
            for conn, time_ns, _ in reader.messages():
                entry = entries[conn.topic]
                entry["count"] += 1
                entry["first"] = time_ns if entry["first"] is None else min(entry["first"], time_ns)
                entry["last"] = time_ns if entry["last"] is None else max(entry["last"], time_ns)
    except Exception as err:  # rosbags raises ReaderError, struct errors... for damaged bags
        raise SourceError(path, f"unreadable bag ({type(err).__name__}: {err})", "unreadable_input") from err
    return [
        {
            "topic": e["topic"],
            "type": e["type"],
            "count": e["count"],
            "rate_hz": _topic_rate_hz(e["count"], e["first"], e["last"]),
        }
        for _, e in sorted(entries.items())
    ]


def format_topics(path: Path, topics: list[dict[str, Any]]) -> str:
    width = max([len(t["topic"]) for t in topics] + [5])
    lines = [f"{path}:"] + [
        f"  {t['topic']:<{width}}  {t['type']:<34} {t['count']:>7} msgs  {t['rate_hz']:6.2f} Hz"
        for t in topics
    ]
    return "\n".join(lines)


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
    """Raw ROS 1 bags (``.bag``) and ROS 2 bags (folders, sqlite3 or MCAP), one item per bag; every
    forward-motion segment becomes an episode."""

    paths: list[str]
    image_topic: str = SACSON_IMAGE_TOPIC
    odom_topic: str = SACSON_ODOM_TOPIC
    rate_hz: float = VINT_SAMPLE_RATE_HZ
    ang_offset: float = 0.0
    kind: str = "rosbag"

    @property
    def output_fps(self) -> int:
        """The dataset's frame rate is the sampling rate (LeRobot stores an integer fps)."""
        if abs(self.rate_hz - round(self.rate_hz)) > 1e-9 or self.rate_hz <= 0:
            raise ValueError(
                f"sample rate {self.rate_hz} Hz must be a positive integer (a LeRobotDataset's fps is an int)"
            )
        return int(round(self.rate_hz))

    def bag_files(self) -> list[Path]:
        files = find_bags(list(self.paths))
        if not files:
            raise FileNotFoundError(
                f"no ROS 1 .bag files or ROS 2 bag folders under {', '.join(map(str, self.paths))}"
            )
        return files

    def prepare(self) -> None:
        """Check, before anything is converted, that the image and odometry topics hold messages in
        at least one bag: a topic that is in none of them is a wrong option (ValueError naming the
        topics the bags have). Bags that cannot be opened or hold no messages are left to the
        conversion, which reports each."""
        with_messages: list[tuple[Path, list[str]]] = []
        for bag in self.bag_files():
            try:
                with open_bag(bag) as reader:
                    topics = sorted({c.topic for c in reader.connections if c.msgcount})
            except Exception:  # reported, per bag, when the bag is converted
                continue
            if topics:
                with_messages.append((bag, topics))
        if not with_messages:
            return
        for topic, option in ((self.image_topic, "--image-topic"), (self.odom_topic, "--odom-topic")):
            if any(topic in topics for _, topics in with_messages):
                continue
            bag, topics = with_messages[0]
            fix = f"set {option} or --robot (safernav-convert bags --list-topics shows the topics)"
            if len(with_messages) == 1:
                raise ValueError(f"{bag}: topic '{topic}' not in bag (has {topics}); {fix}")
            raise ValueError(
                f"topic '{topic}' is in none of the {len(with_messages)} bags ({bag} has {topics}); {fix}"
            )

    def list_items(self) -> list[SourceItem]:
        files = self.bag_files()
        by_name: dict[str, Path] = {}
        for path in files:
            name = bag_name(path)
            if name in by_name and by_name[name] != path:
                raise ValueError(
                    f"two bags share the name '{name}': {by_name[name]} and {path}; episode names must be unique"
                )
            by_name[name] = path
        return [SourceItem(name=name, path=str(by_name[name])) for name in sorted(by_name)]

    def describe(self) -> dict[str, Any]:
        """The manifest's ``source``; its ``kind`` names the bag generation read (:func:`bags_kind`)."""
        return {
            "kind": bags_kind(find_bags(list(self.paths))) if self.paths else self.kind,
            "format": "ROS 1 / ROS 2 bags (rosbags AnyReader)",
            "paths": [str(p) for p in self.paths],
            "image_topic": self.image_topic,
            "odom_topic": self.odom_topic,
            "rate_hz": self.rate_hz,
            "ang_offset": self.ang_offset,
            "synchronisation": "zero-order hold on record time (ViNT process_bags)",
            "motion_cut": "vint_filter_backwards",
        }

    def _read_samples(self, bag: Path) -> list[_Sample]:
        try:
            with open_bag(bag) as reader:
                topics = {c.topic: c for c in reader.connections}
                if not sum(c.msgcount for c in reader.connections):
                    raise SourceError(bag, "empty bag: it holds no messages", "empty_input")
                for topic in (self.image_topic, self.odom_topic):
                    if topic not in topics:
                        raise SourceError(
                            bag, f"topic '{topic}' not in bag (has {sorted(topics)})", "missing_topic"
                        )
                odom_type = topics[self.odom_topic].msgtype
                image_type = topics[self.image_topic].msgtype
                wanted = [c for c in reader.connections if c.topic in (self.image_topic, self.odom_topic)]

                def payloads():
                    for conn, time_ns, raw in reader.messages(connections=wanted):
                        yield conn.topic, time_ns, bytes(raw)

                def decode_odom(raw: bytes):
                    return _odometry_pose(reader.deserialize(raw, odom_type), self.ang_offset)

                samples = zero_order_hold_samples(
                    payloads(),
                    self.image_topic,
                    self.odom_topic,
                    self.rate_hz,
                    reader.start_time,
                    decode_odom,
                )
                for sample in samples:  # keep only the sampled images, decodable
                    _keep_image(sample, reader.deserialize, image_type)
        except SourceError:
            raise
        except Exception as err:  # rosbags raises ReaderError, struct errors... for damaged bags
            raise SourceError(
                bag, f"unreadable bag ({type(err).__name__}: {err})", "unreadable_input"
            ) from err
        if not samples:
            raise SourceError(
                bag,
                f"no synchronised {self.image_topic} + {self.odom_topic} samples at {self.rate_hz} Hz",
                "empty_input",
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
            motion_cut="vint_filter_backwards",  # a raw recording: cut as process_bags.py cuts it
        )
        return [episode], []
