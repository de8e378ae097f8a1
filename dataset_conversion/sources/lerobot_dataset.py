"""An existing LeRobotDataset v3: :class:`LeRobotDatasetSource`.

E.g. a local copy of the Hub's ``lerobot/berkeley_gnm_sac_son``; the image key and the pose fields
are options (:class:`FieldSpec`), and frames are resampled to the policy's frame rate on a fixed
time grid, taking the source frame nearest in time to each grid point (:func:`fixed_grid_indices`).
One item per episode. Frame keys: ``episode_<index:06d>/<source frame_index>``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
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
        return cls(
            match.group("key"), None if start is None else int(start), None if stop is None else int(stop)
        )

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
class LeRobotDatasetSource(SourceDefaults):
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
                raise ValueError(
                    f"LeRobotDataset source '{self.repo_id}' needs a local root (call prepare() first)"
                )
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
            raise ValueError(
                f"{root}: image key '{self.image_key}' is not an image/video feature (image features: {images})"
            )
        for spec_text, want in ((self.position_field, 2), (self.yaw_field, 1)):
            spec = FieldSpec.parse(spec_text)
            if spec.key not in features:
                raise ValueError(
                    f"{root}: pose field '{spec.key}' not in the dataset's features {sorted(features)}"
                )
            dim = int(np.prod(features[spec.key]["shape"]))
            stop = spec.stop if spec.stop is not None else (spec.start + 1 if spec.start is not None else dim)
            if stop > dim or spec.width(dim) != want:
                raise ValueError(
                    f"{root}: field '{spec}' selects {spec.width(dim)} of {dim} values of '{spec.key}', expected {want}"
                )
        if self.fps() + 1e-9 < self.target_fps:
            raise ValueError(
                f"{root}: source frame rate {self.fps()} Hz is below the target {self.target_fps} Hz"
            )

    def list_items(self) -> list[SourceItem]:
        return [
            SourceItem(name=f"episode_{ep:06d}", path=str(self.root))
            for ep in range(self.meta.total_episodes)
        ]

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "format": "LeRobotDataset v3",
            "repo_id": self.repo_id,
            "root": self.root,
            "image_key": self.image_key,
            "position_field": self.position_field,
            "yaw_field": self.yaw_field,
            "source_fps": self.source_fps,
            "resampling": "fixed time grid, nearest source frame",
            "motion_cut": "forward_runs",
        }

    def _episode_table(self, ep: int):
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

        path = Path(self.root) / self.meta.get_data_file_path(ep)  # also loads meta.episodes
        row = self.meta.episodes[ep]
        pos, yaw = FieldSpec.parse(self.position_field), FieldSpec.parse(self.yaw_field)
        columns = sorted(
            {"timestamp", "frame_index", "episode_index", pos.key, yaw.key}
            | ({self.image_key} if self.meta.features[self.image_key]["dtype"] == "image" else set())
        )
        try:
            table = pq.read_table(path, columns=columns)
        except Exception as err:
            raise SourceError(
                path, f"unreadable parquet ({type(err).__name__}: {err})", "unreadable_input"
            ) from err
        table = table.filter(pc.equal(table["episode_index"], ep))
        if table.num_rows == 0:
            raise SourceError(path, f"episode {ep} has no rows (meta says {row['length']})", "empty_input")
        order = np.argsort(np.asarray(table["frame_index"]), kind="stable")
        return path, table.take(order)

    def load(self, item: SourceItem) -> tuple[list[RawEpisode], list[Issue]]:
        ep = int(item.name.split("_")[-1])
        path, table = self._episode_table(ep)
        where = f"{path} (episode {ep})"
        pos_spec, yaw_spec = FieldSpec.parse(self.position_field), FieldSpec.parse(self.yaw_field)
        timestamps = np.asarray(table["timestamp"], dtype=np.float64)
        picks = (
            fixed_grid_indices(timestamps, self.target_fps)
            if self.fps() != self.target_fps
            else np.arange(len(timestamps))
        )
        all_positions = pos_spec.select(np.stack(table[pos_spec.key].to_numpy(zero_copy_only=False))).astype(
            np.float64
        )
        all_yaws = yaw_spec.select(np.stack(table[yaw_spec.key].to_numpy(zero_copy_only=False)))[:, 0].astype(
            np.float64
        )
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
            frames = decode_video_frames(
                video, [shift + float(t) for t in timestamps], 1e-4, self.video_backend, return_uint8=True
            )
        except Exception as err:
            raise SourceError(
                video, f"cannot decode frames of {where} ({type(err).__name__}: {err})", "unreadable_input"
            ) from err
        return [np.ascontiguousarray(f.permute(1, 2, 0).numpy()) for f in frames]
