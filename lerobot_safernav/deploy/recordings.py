"""Recordings to replay or to build a topomap from, each read into a :class:`RecordedEpisode`.

* :func:`read_image_folder`: ``0.jpg, 1.jpg, ...`` (ViNT's trajectory layout, with its
  ``traj_data.pkl`` poses when present);
* :func:`read_dataset_episode`: one episode of a SAFER-Nav LeRobotDataset (masks, poses, timestamps);
* :func:`read_bag_recording`: a ROS 1 or ROS 2 bag sampled at the policy's rate exactly as
  ``safernav-convert bags`` samples it (ViNT's zero-order hold), with the odometry poses; an
  unreadable frame stops it, or is left out (``skip_unreadable``) as the conversion drops it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_safernav import schema
from lerobot_safernav.deploy import navigation


@dataclass
class RecordedEpisode:
    """Frames of a recording; masks, poses (x, y, yaw in a world frame) and timestamps when known;
    ``skipped`` names each frame of the source that was left out as unreadable ("<file>: <reason>")."""

    frames: list[np.ndarray]
    timestamps: np.ndarray | None = None
    masks: list[np.ndarray] | None = None
    poses: np.ndarray | None = None
    source: str = "frames"
    skipped: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = len(self.frames)
        if n == 0:
            raise ValueError(f"{self.source}: no frames")
        for name, values in (("timestamps", self.timestamps), ("masks", self.masks), ("poses", self.poses)):
            if values is not None and len(values) != n:
                raise ValueError(f"{self.source}: {len(values)} {name} for {n} frames")


def read_image_folder(folder: str | Path) -> RecordedEpisode:
    """``<folder>/<i>.jpg|png`` sorted by integer name (ViNT's trajectory layout); if the folder also
    has ViNT's ``traj_data.pkl`` ({"position": (T, 2), "yaw": (T,)}), its poses are used."""
    files = navigation.integer_named_images(folder)
    frames = [navigation.load_rgb(p) for p in files]
    poses = None
    traj = Path(folder) / "traj_data.pkl"
    if traj.is_file():
        import pickle

        with traj.open("rb") as fh:
            data = pickle.load(fh)
        position, yaw = (
            np.asarray(data["position"], dtype=np.float64),
            np.asarray(data["yaw"], dtype=np.float64).reshape(-1),
        )
        if len(position) == len(frames) == len(yaw):
            poses = np.concatenate([position[:, :2], yaw[:, None]], axis=1)
    return RecordedEpisode(frames, poses=poses, source=str(folder))


def _to_uint8_hwc(image) -> np.ndarray:
    """A LeRobot image tensor (3, H, W) float in [0, 1] (or uint8) -> (H, W, 3) uint8."""
    arr = image.numpy() if hasattr(image, "numpy") else np.asarray(image)
    if arr.ndim == 3 and arr.shape[0] == 3 and arr.shape[-1] != 3:
        arr = np.moveaxis(arr, 0, -1)
    if arr.dtype != np.uint8:
        arr = np.clip(np.rint(arr * 255.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(arr)


def read_bag_recording(
    bag: str | Path,
    image_topic: str,
    odom_topic: str,
    rate_hz: float = schema.DEFAULT_FPS,
    *,
    skip_unreadable: bool = False,
) -> RecordedEpisode:
    """A ROS 1 ``.bag`` or ROS 2 bag folder, sampled at ``rate_hz`` as the conversion samples it:
    frames, odometry poses and the frames' record times (s, from the first). An unreadable frame
    raises ``SourceError`` naming it (a replay cannot skip frames without changing the timing); with
    ``skip_unreadable`` it is left out with its pose and time and named in ``skipped``."""
    from dataset_conversion.sources import RosBagSource, SourceError

    source = RosBagSource(paths=[str(bag)], image_topic=image_topic, odom_topic=odom_topic, rate_hz=rate_hz)
    items = source.list_items()
    if len(items) != 1:
        raise ValueError(f"'{bag}' holds {len(items)} bags; pass one bag file or ROS 2 bag folder")
    episode = source.load(items[0])[0][0]
    frames, kept, skipped = [], [], []
    for i in range(episode.num_frames):
        try:
            frames.append(episode.read_frame(i))
        except SourceError as err:
            if not skip_unreadable:
                raise
            skipped.append(str(err))
            continue
        kept.append(i)
    if skipped and not frames:
        raise ValueError(f"'{bag}': none of its {len(skipped)} frames is readable (first: {skipped[0]})")
    poses = np.concatenate([episode.positions, episode.yaws[:, None]], axis=1)[kept]
    times = np.asarray(episode.timestamps_s)[kept]
    return RecordedEpisode(frames, times, poses=poses, source=str(bag), skipped=skipped)


def read_dataset_episode(root: str | Path, episode: int, repo_id: str | None = None) -> RecordedEpisode:
    """One episode of a SAFER-Nav LeRobotDataset at ``root``: frames, masks, poses, timestamps."""
    if not Path(root).is_dir():  # else LeRobot would look for the folder's name on the Hub
        raise FileNotFoundError(f"dataset root '{root}' is not a folder")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    repo_id = repo_id or Path(root).name
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    if not 0 <= episode < meta.total_episodes:
        raise ValueError(f"dataset '{root}' has episodes 0..{meta.total_episodes - 1}, not {episode}")
    dataset = LeRobotDataset(repo_id, root=root, episodes=[episode])
    rows = [dataset[i] for i in range(len(dataset))]
    frames = [_to_uint8_hwc(r[schema.IMAGE_KEY]) for r in rows]
    masks = (
        [schema.image_to_mask(_to_uint8_hwc(r[schema.MASK_KEY])) for r in rows]
        if schema.MASK_KEY in rows[0]
        else None
    )
    poses = (
        np.stack([r[schema.POSE_KEY].numpy() for r in rows]).astype(np.float64)
        if schema.POSE_KEY in rows[0]
        else None
    )
    timestamps = np.array([float(r["timestamp"]) for r in rows])
    return RecordedEpisode(frames, timestamps, masks, poses, source=f"{root} episode {episode}")


def topomap_from_dataset_episode(
    root: str | Path, episode: int, every: int = 4, repo_id: str | None = None
) -> navigation.Topomap:
    """A topomap of every ``every``-th frame (and the last) of a recorded LeRobotDataset episode, as
    ViNT's create_topomap.py records one node per interval while a traversal is replayed."""
    return navigation.Topomap.from_frames(read_dataset_episode(root, episode, repo_id).frames, every)
