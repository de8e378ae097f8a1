"""Read a converted dataset back as numpy arrays, straight from its parquet files.

Used by tests and the benchmark to compare datasets exactly (decoded pixels, masks, poses,
labels, episode order) without LeRobot's float conversion; :func:`frames_equal` says what differs.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from lerobot_safernav import schema

COLUMNS = ("episode_index", "frame_index", "index", "timestamp", schema.POSE_KEY, schema.ACTION_KEY)


def _decode_png(cell: dict) -> np.ndarray:
    with Image.open(io.BytesIO(cell["bytes"])) as pil:
        return np.asarray(pil)


def _decode_videos(root: Path, keys: list[str]) -> dict[str, np.ndarray]:
    """The frames of the video ``keys``, in index order, as LeRobot decodes them (uint8 HWC)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(root.name, root=root, return_uint8=True)
    rows = sorted((int(item["index"]), item) for item in (dataset[i] for i in range(len(dataset))))
    return {key: np.stack([item[key].permute(1, 2, 0).numpy() for _, item in rows]) for key in keys}


def read_frames(root: str | Path) -> dict[str, np.ndarray]:
    """All rows of the dataset at ``root`` in index order: RGB (N,H,W,3) uint8, traversable masks
    (N,H,W) bool (from the stored PNG or video frame), raw mask images, and the numeric columns."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((Path(root) / "data").rglob("*.parquet"))
    table = pa.concat_tables([pq.read_table(f) for f in files])
    order = np.argsort(np.asarray(table["index"]), kind="stable")
    table = table.take(order)
    out: dict[str, np.ndarray] = {}
    for key in COLUMNS:
        values = table[key].to_pylist()
        out[key] = np.asarray(values)
    videos = [key for key in (schema.IMAGE_KEY, schema.MASK_KEY) if key not in table.column_names]
    decoded = _decode_videos(Path(root), videos) if videos else {}
    for name, key in (("rgb", schema.IMAGE_KEY), ("mask_image", schema.MASK_KEY)):
        out[name] = (
            decoded[key] if key in decoded else np.stack([_decode_png(c) for c in table[key].to_pylist()])
        )
    out["traversable"] = np.stack([schema.image_to_mask(m) for m in out["mask_image"]])
    return out


def frames_equal(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> list[str]:
    """Names of the columns that differ between two :func:`read_frames` results (empty = equal)."""
    diffs = []
    for key in sorted(set(a) | set(b)):
        if key not in a or key not in b or a[key].shape != b[key].shape or not np.array_equal(a[key], b[key]):
            diffs.append(key)
    return diffs
