"""Readers for the three on-disk formats HuRoN/SACSoN comes in.

Every source lists its *items* (the unit of splitting, sharding and resuming: a trajectory folder,
a bag file, an episode) in a deterministic order, and loads one item into :class:`RawEpisode`
trajectories (poses, timestamps when known, and a lazy frame reader) plus the :class:`Issue` list
of what was wrong with it. A problem that makes a whole item unusable (no poses, a NaN pose, a
damaged bag) raises :class:`SourceError` naming the file at fault; the conversion records it and
skips the item. What happens next is the same for every source (``pipeline``): the trajectory is
cut wherever the robot does not move forward (:func:`forward_segments`, ViNT's
``filter_backwards``; ``--keep-backward`` turns it off), and a frame that cannot be decoded is
dropped alone - the trajectory is split there, as at any gap in the data - with each dropped frame
counted, per input, in the summary and the manifest.

1. :class:`VintTrajectorySource` - ViNT-processed folders ``<root>/<traj>/{0..T-1}.jpg`` plus
   ``traj_data.pkl`` (``{"position": (T, 2), "yaw": (T,)}``), optionally with ViNT's
   ``data_splits/<name>/{train,test}/traj_names.txt``. Frame keys: ``<traj>/<i>``.
2. :class:`RosBagSource` - raw SACSoN ROS 1 bags read with the pure-Python ``rosbags`` library:
   ``/fisheye_image/compressed`` (``sensor_msgs/CompressedImage``) and ``/odometry``
   (``nav_msgs/Odometry``), synchronised and resampled as ViNT's ``process_bags.py`` does
   (zero-order hold at 4 Hz on bag record times; the steps alternate as the messages fall, e.g.
   0.2/0.3 s, and the manifest records them). Episodes are named ``<bag stem>_<k>`` (k-th forward
   segment) and frame keys are ``<bag stem>_<k>/<i>``, the names ``process_bags.py`` gives its
   output folders.
3. :class:`LeRobotDatasetSource` - an existing LeRobotDataset v3 (e.g. a local copy of the Hub's
   ``lerobot/berkeley_gnm_sac_son``); the image key and the pose fields are options, frames are
   resampled to the policy's frame rate on a fixed time grid, taking the source frame nearest in
   time to each grid point (:func:`fixed_grid_indices`). Frame keys:
   ``episode_<index:06d>/<source frame_index>``.
"""

from __future__ import annotations

import io
import math
import pickle
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

TRAJ_DATA_FILE = "traj_data.pkl"
SACSON_IMAGE_TOPIC = "/fisheye_image/compressed"
SACSON_ODOM_TOPIC = "/odometry"
VINT_SAMPLE_RATE_HZ = 4.0
# ViNT's process_data_utils.is_backwards: a step is "backwards" when its displacement along the
# previous heading is below this (metres), so standing still also cuts a trajectory.
FORWARD_EPS_M = 1e-5
_JPG_NAME = re.compile(r"^(\d+)\.jpg$")


class SourceError(Exception):
    """An input item (or one segment of it) cannot be converted; ``file`` is the file at fault."""

    def __init__(self, file: str | Path, reason: str) -> None:
        super().__init__(f"{file}: {reason}")
        self.file = str(file)
        self.reason = reason


@dataclass
class Issue:
    """One problem found in the inputs, as listed in the conversion summary."""

    item: str
    file: str
    reason: str

    def to_dict(self) -> dict[str, str]:
        return {"item": self.item, "file": self.file, "reason": self.reason}


@dataclass(frozen=True)
class SourceItem:
    """A unit of conversion: its stable ``name`` orders, splits and shards the data set."""

    name: str
    path: str


@dataclass
class RawEpisode:
    """One trajectory (or a piece of one) before preprocessing: poses in its world frame and a frame reader.

    With ``numbered_segments`` (raw bags) its forward segments are named ``<name>_<k>`` and their
    masks keyed ``<name>_<k>/<i>``, as the folders ViNT's ``process_bags.py`` writes; otherwise a
    segment keeps the item's name (``<name>_<k>`` once it is cut) and the per-frame ``mask_keys``.
    """

    name: str
    positions: np.ndarray  # (T, 2) float64, metres
    yaws: np.ndarray  # (T,) float64, radians
    frame_files: list[str]  # what to name when frame i cannot be read
    mask_keys: list[str]  # keys for precomputed masks (PrecomputedMaskFolder); empty with numbered_segments
    read_frame: Callable[[int], np.ndarray]  # i -> (H, W, 3) uint8 RGB; raises SourceError
    source_file: str  # the file to name for episode-level problems
    timestamps_s: np.ndarray | None = None  # (T,) source times of the frames, when the source has them
    numbered_segments: bool = False
    offset: int = 0  # index of frame 0 in the item's trajectory
    item_file: str | None = None  # the item's own file, which names its pieces (default: source_file)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return len(self.positions)

    def piece(self, start: int, stop: int, name: str, mask_keys: list[str] | None = None) -> RawEpisode:
        """Frames ``start:stop`` as an episode of their own, named by the item's file and their
        indices in the item's trajectory, so an issue about it says where it came from."""
        base = self.item_file or self.source_file
        first, last = self.offset + start, self.offset + stop - 1
        read = self.read_frame
        return RawEpisode(
            name=name,
            positions=self.positions[start:stop],
            yaws=self.yaws[start:stop],
            frame_files=self.frame_files[start:stop],
            mask_keys=list(mask_keys) if mask_keys is not None else self.mask_keys[start:stop],
            read_frame=lambda i: read(start + i),
            source_file=f"{base} (episode {name}: frames {first}..{last})",
            timestamps_s=None if self.timestamps_s is None else self.timestamps_s[start:stop],
            offset=first,
            item_file=base,
            extra=dict(self.extra),
        )


def decode_rgb(data: bytes, file: str) -> np.ndarray:
    """Decode JPEG/PNG bytes to an (H, W, 3) uint8 RGB array with PIL (ViNT's loader uses PIL)."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as pil:
            return np.asarray(pil.convert("RGB"))
    except Exception as err:  # PIL raises OSError, SyntaxError, ValueError... for bad data
        raise SourceError(file, f"unreadable image ({type(err).__name__}: {err})") from err


def read_rgb_file(path: Path) -> np.ndarray:
    try:
        data = path.read_bytes()
    except OSError as err:
        raise SourceError(path, f"unreadable image ({err})") from err
    return decode_rgb(data, str(path))


def first_non_finite(positions: np.ndarray, yaws: np.ndarray) -> int | None:
    bad = ~(np.isfinite(positions).all(axis=1) & np.isfinite(yaws))
    return int(np.argmax(bad)) if bad.any() else None


def check_poses(positions: np.ndarray, yaws: np.ndarray, file: str) -> None:
    """Raise SourceError naming ``file`` for NaN/inf poses (with the first bad frame)."""
    bad = first_non_finite(positions, yaws)
    if bad is not None:
        raise SourceError(file, f"non-finite pose at frame {bad}: position {positions[bad].tolist()}, yaw {float(yaws[bad])}")


def forward_segments(positions: np.ndarray, yaws: np.ndarray, eps: float = FORWARD_EPS_M) -> list[tuple[int, int]]:
    """[start, stop) frame ranges of maximal forward-moving runs, as ViNT's ``filter_backwards`` cuts.

    Step i-1 -> i is forward when its displacement projected on heading yaw[i-1] is >= ``eps``;
    a run of forward steps a..b (step indices) gives the frames a-1..b.
    """
    if len(positions) < 2:
        return []
    delta = np.diff(positions, axis=0)
    along = delta[:, 0] * np.cos(yaws[:-1]) + delta[:, 1] * np.sin(yaws[:-1])
    forward = along >= eps  # forward[j] is the step from frame j to frame j+1
    segments, start = [], None
    for j, is_forward in enumerate(forward):
        if is_forward and start is None:
            start = j
        elif not is_forward and start is not None:
            segments.append((start, j + 1))
            start = None
    if start is not None:
        segments.append((start, len(positions)))
    return segments


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


# --------------------------------------------------------------------------------------------
# 1. ViNT trajectory folders
# --------------------------------------------------------------------------------------------


def read_vint_data_splits(split_dir: str | Path) -> dict[str, str]:
    """ViNT's ``data_splits/<name>/`` folder -> {trajectory name: "train" | "val"} ("test" -> "val")."""
    split_dir = Path(split_dir)
    assignment: dict[str, str] = {}
    found = False
    for vint_split, ours in (("train", "train"), ("test", "val")):
        names_file = split_dir / vint_split / "traj_names.txt"
        if not names_file.is_file():
            continue
        found = True
        for line in names_file.read_text().splitlines():
            name = line.strip()
            if not name:
                continue
            if assignment.get(name, ours) != ours:
                raise ValueError(f"{names_file}: trajectory '{name}' is listed in both train and test")
            assignment[name] = ours
    if not found:
        raise FileNotFoundError(f"{split_dir}: neither train/traj_names.txt nor test/traj_names.txt exists")
    return assignment


def _numbered_jpgs(folder: Path) -> dict[int, Path]:
    frames = {}
    for path in folder.iterdir():
        match = _JPG_NAME.match(path.name)
        if match:
            frames[int(match.group(1))] = path
    return frames


def _load_traj_data(pkl: Path) -> tuple[np.ndarray, np.ndarray]:
    # traj_data.pkl is a plain pickle (ViNT's format); only open data sets you trust.
    try:
        with pkl.open("rb") as fh:
            data = pickle.load(fh)
    except Exception as err:
        raise SourceError(pkl, f"unreadable pickle ({type(err).__name__}: {err})") from err
    if not isinstance(data, dict) or "position" not in data or "yaw" not in data:
        keys = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise SourceError(pkl, f"expected a dict with 'position' and 'yaw', got {keys}")
    try:
        positions = np.asarray(data["position"], dtype=np.float64)
        yaws = np.asarray(data["yaw"], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise SourceError(pkl, f"'position'/'yaw' are not numeric arrays ({err})") from err
    if positions.ndim != 2 or positions.shape[1] < 2:
        raise SourceError(pkl, f"'position' must be (T, 2), got shape {positions.shape}")
    positions = positions[:, :2]
    if yaws.ndim == 2 and yaws.shape[1] == 1:
        yaws = yaws[:, 0]
    if yaws.ndim != 1:
        raise SourceError(pkl, f"'yaw' must be (T,), got shape {yaws.shape}")
    if len(positions) != len(yaws):
        raise SourceError(pkl, f"mismatched lengths: position has {len(positions)} rows, yaw has {len(yaws)}")
    return positions, yaws


@dataclass
class VintTrajectorySource:
    """ViNT-processed trajectory folders (the output of ViNT's ``process_bags.py``)."""

    root: str
    data_splits: str | None = None
    kind: str = "vint"

    def list_items(self) -> list[SourceItem]:
        root = Path(self.root)
        if not root.is_dir():
            raise FileNotFoundError(f"trajectory root '{root}' is not a folder")
        items = []
        for sub in sorted(p for p in root.iterdir() if p.is_dir()):
            has_pkl = (sub / TRAJ_DATA_FILE).is_file()
            if has_pkl or any(_JPG_NAME.match(p.name) for p in sub.iterdir()):
                items.append(SourceItem(name=sub.name, path=str(sub)))
        if not items:
            raise FileNotFoundError(f"'{root}' has no trajectory folders (<traj>/{TRAJ_DATA_FILE} + <i>.jpg)")
        return items

    def predefined_splits(self) -> dict[str, str] | None:
        return read_vint_data_splits(self.data_splits) if self.data_splits else None

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "format": "ViNT trajectory folders (<traj>/<i>.jpg + traj_data.pkl)",
                "root": str(self.root), "data_splits": self.data_splits}

    def load(self, item: SourceItem) -> tuple[list[RawEpisode], list[Issue]]:
        folder = Path(item.path)
        pkl = folder / TRAJ_DATA_FILE
        if not pkl.is_file():
            raise SourceError(pkl, "missing")
        positions, yaws = _load_traj_data(pkl)
        frames = _numbered_jpgs(folder)
        if len(frames) != len(positions):
            raise SourceError(pkl, f"mismatched lengths: {len(positions)} poses but {len(frames)} <i>.jpg images in {folder}")
        missing = [i for i in range(len(positions)) if i not in frames]
        if missing:
            raise SourceError(folder / f"{missing[0]}.jpg", f"missing (images must be numbered 0..{len(positions) - 1})")
        check_poses(positions, yaws, str(pkl))
        paths = [frames[i] for i in range(len(positions))]
        episode = RawEpisode(
            name=item.name,
            positions=positions,
            yaws=yaws,
            frame_files=[str(p) for p in paths],
            mask_keys=[f"{item.name}/{i}" for i in range(len(paths))],
            read_frame=lambda i: read_rgb_file(paths[i]),
            source_file=str(folder),
        )
        return [episode], []


# --------------------------------------------------------------------------------------------
# 2. Raw ROS 1 bags
# --------------------------------------------------------------------------------------------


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


def zero_order_hold_samples(messages, image_topic: str, odom_topic: str, rate_hz: float, start_ns: int, decode_odom):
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
class RosBagSource:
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
            raise ValueError(f"sample rate {self.rate_hz} Hz must be a positive integer (a LeRobotDataset's fps is an int)")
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
                raise ValueError(f"two bags share the name '{path.stem}': {by_name[path.stem]} and {path}; episode names must be unique")
            by_name[path.stem] = path
        return [SourceItem(name=name, path=str(by_name[name])) for name in sorted(by_name)]

    def predefined_splits(self) -> dict[str, str] | None:
        return None

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "format": "ROS 1 bags (rosbags)", "paths": [str(p) for p in self.paths],
                "image_topic": self.image_topic, "odom_topic": self.odom_topic, "rate_hz": self.rate_hz,
                "ang_offset": self.ang_offset, "synchronisation": "zero-order hold on record time (ViNT process_bags)"}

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
                    payloads(), self.image_topic, self.odom_topic, self.rate_hz, reader.start_time, decode_odom
                )
                for sample in samples:  # keep only the JPEG bytes of the sampled images
                    _keep_jpeg_bytes(sample, typestore, image_type)
        except SourceError:
            raise
        except Exception as err:  # rosbags raises ReaderError, struct errors... for damaged bags
            raise SourceError(bag, f"unreadable bag ({type(err).__name__}: {err})") from err
        if not samples:
            raise SourceError(bag, f"no synchronised {self.image_topic} + {self.odom_topic} samples at {self.rate_hz} Hz")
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
            timestamps_s=np.array([(s.image_time_ns - samples[0].image_time_ns) / 1e9 for s in samples]),  # the frames' times
            numbered_segments=True,
        )
        return [episode], []


# --------------------------------------------------------------------------------------------
# 3. An existing LeRobotDataset
# --------------------------------------------------------------------------------------------

_FIELD_SPEC = re.compile(r"^(?P<key>[^\[\]]+?)(?:\[(?P<start>\d+)(?::(?P<stop>\d+))?\])?$")


@dataclass(frozen=True)
class FieldSpec:
    """A column and an optional index/slice: ``observation.state[0:2]``, ``observation.yaw[0]``, ``yaw``."""

    key: str
    start: int | None = None
    stop: int | None = None

    @classmethod
    def parse(cls, spec: str) -> FieldSpec:
        match = _FIELD_SPEC.match(spec.strip())
        if not match:
            raise ValueError(f"field spec '{spec}' must look like KEY, KEY[i] or KEY[i:j]")
        start = match.group("start")
        stop = match.group("stop")
        return cls(match.group("key"), None if start is None else int(start), None if stop is None else int(stop))

    def width(self, feature_dim: int) -> int:
        if self.start is None:
            return feature_dim
        return (self.stop if self.stop is not None else self.start + 1) - self.start

    def select(self, values: np.ndarray) -> np.ndarray:
        """(T, D) column -> (T, width) selection."""
        values = values.reshape(len(values), -1)
        if self.start is None:
            return values
        stop = self.stop if self.stop is not None else self.start + 1
        return values[:, self.start : stop]

    def __str__(self) -> str:
        if self.start is None:
            return self.key
        return f"{self.key}[{self.start}]" if self.stop is None else f"{self.key}[{self.start}:{self.stop}]"


def fixed_grid_indices(timestamps: np.ndarray, target_fps: float, tolerance_s: float = 1e-4) -> np.ndarray:
    """Indices of the frames nearest in time to t0 + k / target_fps, for k while the grid stays
    inside the episode (an exact tie, within ``tolerance_s``, takes the earlier frame).

    Nearest, not the latest frame at or before each grid time: a kept frame is then at most half
    a source period from its grid time instead of up to a whole one, with no systematic lag.
    The steps still vary when the rates do not divide (10 -> 4 Hz: 2 or 3 source frames, 0.2 or
    0.3 s); the conversion manifest records the measured steps."""
    timestamps = np.asarray(timestamps, dtype=np.float64)
    t0 = timestamps[0]
    num = int(math.floor((timestamps[-1] - t0) * target_fps + tolerance_s * target_fps)) + 1
    grid = t0 + np.arange(num) / target_fps
    after = np.clip(np.searchsorted(timestamps, grid, side="left"), 0, len(timestamps) - 1)
    before = np.clip(after - 1, 0, len(timestamps) - 1)
    later_is_nearer = (timestamps[after] - grid) < (grid - timestamps[before]) - tolerance_s
    return np.where(later_is_nearer, after, before)


@dataclass
class LeRobotDatasetSource:
    """An existing LeRobotDataset v3 (images or videos); one item per episode."""

    repo_id: str
    root: str | None = None
    image_key: str = "observation.images.image"
    position_field: str = "observation.state[0:2]"
    yaw_field: str = "observation.state[2]"
    source_fps: float | None = None
    target_fps: float = VINT_SAMPLE_RATE_HZ
    video_backend: str | None = None
    kind: str = "lerobot"
    _meta: Any = field(default=None, repr=False, compare=False)

    def __getstate__(self):  # the metadata object is rebuilt in worker processes
        state = dict(self.__dict__)
        state["_meta"] = None
        return state

    @property
    def meta(self):
        if self._meta is None:
            from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

            if self.root is None:
                raise ValueError(f"LeRobotDataset source '{self.repo_id}' needs a local root (call prepare() first)")
            self._meta = LeRobotDatasetMetadata(self.repo_id, root=self.root)
        return self._meta

    def prepare(self) -> None:
        """Download the dataset when no local root is given, then check the configured keys."""
        if self.root is None:
            from lerobot.datasets.lerobot_dataset import LeRobotDataset

            self.root = str(LeRobotDataset(self.repo_id).root)
        self.check_fields()

    def fps(self) -> float:
        return float(self.source_fps if self.source_fps is not None else self.meta.fps)

    def check_fields(self) -> None:
        features = self.meta.features
        root = self.root
        if self.image_key not in features or features[self.image_key]["dtype"] not in ("image", "video"):
            images = sorted(k for k, v in features.items() if v["dtype"] in ("image", "video"))
            raise ValueError(f"{root}: image key '{self.image_key}' is not an image/video feature (image features: {images})")
        for spec_text, want in ((self.position_field, 2), (self.yaw_field, 1)):
            spec = FieldSpec.parse(spec_text)
            if spec.key not in features:
                raise ValueError(f"{root}: pose field '{spec.key}' not in the dataset's features {sorted(features)}")
            dim = int(np.prod(features[spec.key]["shape"]))
            stop = spec.stop if spec.stop is not None else (spec.start + 1 if spec.start is not None else dim)
            if stop > dim or spec.width(dim) != want:
                raise ValueError(f"{root}: field '{spec}' selects {spec.width(dim)} of {dim} values of '{spec.key}', expected {want}")
        if self.fps() + 1e-9 < self.target_fps:
            raise ValueError(f"{root}: source frame rate {self.fps()} Hz is below the target {self.target_fps} Hz")

    def list_items(self) -> list[SourceItem]:
        return [SourceItem(name=f"episode_{ep:06d}", path=str(self.root)) for ep in range(self.meta.total_episodes)]

    def predefined_splits(self) -> dict[str, str] | None:
        return None

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "format": "LeRobotDataset v3", "repo_id": self.repo_id, "root": self.root,
                "image_key": self.image_key, "position_field": self.position_field, "yaw_field": self.yaw_field,
                "source_fps": self.source_fps, "resampling": "fixed time grid, nearest source frame"}

    def _episode_table(self, ep: int):
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

        path = Path(self.root) / self.meta.get_data_file_path(ep)  # also loads meta.episodes
        row = self.meta.episodes[ep]
        pos, yaw = FieldSpec.parse(self.position_field), FieldSpec.parse(self.yaw_field)
        columns = sorted({"timestamp", "frame_index", "episode_index", pos.key, yaw.key}
                         | ({self.image_key} if self.meta.features[self.image_key]["dtype"] == "image" else set()))
        try:
            table = pq.read_table(path, columns=columns)
        except Exception as err:
            raise SourceError(path, f"unreadable parquet ({type(err).__name__}: {err})") from err
        table = table.filter(pc.equal(table["episode_index"], ep))
        if table.num_rows == 0:
            raise SourceError(path, f"episode {ep} has no rows (meta says {row['length']})")
        order = np.argsort(np.asarray(table["frame_index"]), kind="stable")
        return path, table.take(order)

    def load(self, item: SourceItem) -> tuple[list[RawEpisode], list[Issue]]:
        ep = int(item.name.split("_")[-1])
        path, table = self._episode_table(ep)
        where = f"{path} (episode {ep})"
        pos_spec, yaw_spec = FieldSpec.parse(self.position_field), FieldSpec.parse(self.yaw_field)
        timestamps = np.asarray(table["timestamp"], dtype=np.float64)
        picks = fixed_grid_indices(timestamps, self.target_fps) if self.fps() != self.target_fps else np.arange(len(timestamps))
        all_positions = pos_spec.select(np.stack(table[pos_spec.key].to_numpy(zero_copy_only=False))).astype(np.float64)
        all_yaws = yaw_spec.select(np.stack(table[yaw_spec.key].to_numpy(zero_copy_only=False)))[:, 0].astype(np.float64)
        check_poses(all_positions, all_yaws, where)  # any bad source row, even one resampling would drop
        positions, yaws = all_positions[picks], all_yaws[picks]
        frame_indices = np.asarray(table["frame_index"])[picks]
        files = [f"{where} frame {int(i)}" for i in frame_indices]
        if self.meta.features[self.image_key]["dtype"] == "image":
            cells = table[self.image_key].to_pylist()
            blobs = [cells[int(i)]["bytes"] for i in picks]
            read_frame = lambda i: decode_rgb(blobs[i], files[i])  # noqa: E731
        else:
            frames = self._decode_video(ep, timestamps[picks], where)
            read_frame = lambda i: frames[i]  # noqa: E731
        episode = RawEpisode(
            name=item.name,
            positions=positions,
            yaws=yaws,
            frame_files=files,
            mask_keys=[f"{item.name}/{int(i)}" for i in frame_indices],
            read_frame=read_frame,
            source_file=where,
            timestamps_s=timestamps[picks],
        )
        return [episode], []

    def _decode_video(self, ep: int, timestamps: np.ndarray, where: str) -> list[np.ndarray]:
        """All picked frames at once (LeRobot's decoder seeks per call): a video that cannot be decoded
        fails its whole episode, unlike a single unreadable stored image."""
        from lerobot.datasets.video_utils import decode_video_frames

        video = Path(self.root) / self.meta.get_video_file_path(ep, self.image_key)
        row = self.meta.episodes[ep]
        shift = float(row[f"videos/{self.image_key}/from_timestamp"])
        try:
            frames = decode_video_frames(video, [shift + float(t) for t in timestamps], 1e-4, self.video_backend, return_uint8=True)
        except Exception as err:
            raise SourceError(video, f"cannot decode frames of {where} ({type(err).__name__}: {err})") from err
        return [np.ascontiguousarray(f.permute(1, 2, 0).numpy()) for f in frames]
