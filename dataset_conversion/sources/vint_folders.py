"""ViNT-processed trajectory folders: :class:`VintTrajectorySource`.

``<root>/<traj>/{0..T-1}.jpg`` plus ``traj_data.pkl`` (``{"position": (T, 2), "yaw": (T,)}``), the
output of ViNT's ``process_bags.py``, optionally with ViNT's ``data_splits/<name>/{train,test}/traj_names.txt``
(:func:`read_vint_data_splits`). One item per trajectory folder. Frame keys: ``<traj>/<i>``.
"""

from __future__ import annotations

import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dataset_conversion.sources.base import (
    Issue,
    RawEpisode,
    SourceDefaults,
    SourceError,
    SourceItem,
    check_poses,
    read_rgb_file,
)

TRAJ_DATA_FILE = "traj_data.pkl"
_JPG_NAME = re.compile(r"^(\d+)\.jpg$")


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
        raise SourceError(
            pkl, f"unreadable pickle ({type(err).__name__}: {err})", "unreadable_input"
        ) from err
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
class VintTrajectorySource(SourceDefaults):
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
        return {
            "kind": self.kind,
            "format": "ViNT trajectory folders (<traj>/<i>.jpg + traj_data.pkl)",
            "root": str(self.root),
            "data_splits": self.data_splits,
            "motion_cut": "forward_runs",
        }

    def load(self, item: SourceItem) -> tuple[list[RawEpisode], list[Issue]]:
        folder = Path(item.path)
        pkl = folder / TRAJ_DATA_FILE
        if not pkl.is_file():
            raise SourceError(pkl, "missing")
        positions, yaws = _load_traj_data(pkl)
        frames = _numbered_jpgs(folder)
        if len(frames) != len(positions):
            raise SourceError(
                pkl,
                f"mismatched lengths: {len(positions)} poses but {len(frames)} <i>.jpg images in {folder}",
            )
        missing = [i for i in range(len(positions)) if i not in frames]
        if missing:
            raise SourceError(
                folder / f"{missing[0]}.jpg", f"missing (images must be numbered 0..{len(positions) - 1})"
            )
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
