"""Resumable staging: every converted source item is stored on its own, atomically.

Layout under the staging folder (default ``<output>.staging/``)::

    run_config.json          what the staged items depend on (source options, segmenter, frame
                             options); a resumed run must match it while items are staged
    items/<key>.e<j>.npz     episode j of the item (RGB, bit-packed masks, poses), one file each
    items/<key>.json         the item's record - written last, so it marks the item as done

Each record holds what it was made from (``staged_for``: a fingerprint of the input's files -
their names, sizes and modification times - and the item's split): an item is done only when
both still match, so an input replaced at the same path is read again. An interrupted run leaves
at most a half-written ``.tmp`` file, which the next run overwrites; items done are never
converted twice, so resuming neither duplicates nor loses episodes. The final dataset is written from the records in a fixed order, so an interrupted and
resumed run produces the same dataset as an uninterrupted one.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from dataset_conversion.pipeline import ProcessedEpisode

RUN_CONFIG_FILE = "run_config.json"
ITEMS_DIR = "items"


class StagingMismatchError(ValueError):
    """The staging folder was made with other options than the current run."""


def item_key(name: str) -> str:
    """A file-system-safe, collision-free file stem for an item name."""
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", name)[:80]
    return f"{safe}-{hashlib.sha1(name.encode()).hexdigest()[:8]}"


def input_fingerprint(path: str | Path) -> str:
    """sha256 of the names, sizes and modification times of the files at ``path`` (a file, or every
    file under a folder): changes when an input is replaced, without reading its contents."""
    path = Path(path)
    if path.is_file():
        base, files = path.parent, [path]
    elif path.is_dir():
        base, files = path, sorted(p for p in path.rglob("*") if p.is_file())
    else:
        return "missing"
    digest = hashlib.sha256()
    for file in files:
        stat = file.stat()
        digest.update(f"{file.relative_to(base)}\0{stat.st_size}\0{stat.st_mtime_ns}\n".encode())
    return digest.hexdigest()


def _atomic_write_bytes(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_json_atomic(path: Path, data: Any) -> None:
    _atomic_write_bytes(
        path, lambda fh: fh.write((json.dumps(data, indent=2, sort_keys=True) + "\n").encode())
    )


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    diffs = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            diffs.extend(_differences(a, b, f"{prefix}{key}."))
        elif a != b:
            diffs.append(f"{prefix}{key}: staged {a!r}, now {b!r}")
    return diffs


class Staging:
    """Per-item staging store (see the module docstring)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.items_dir = self.root / ITEMS_DIR

    def open(self, run_config: dict) -> None:
        """Create the folder, or check that an existing one holding staged items was made with the
        same ``run_config`` (one with no item staged takes the new config: nothing in it is lost)."""
        self.items_dir.mkdir(parents=True, exist_ok=True)
        path = self.root / RUN_CONFIG_FILE
        if path.exists() and self.record_names():
            staged = json.loads(path.read_text())
            diffs = _differences(staged, json.loads(json.dumps(run_config)))
            if diffs:
                raise StagingMismatchError(
                    f"{path}: staged items were converted with other options ({'; '.join(diffs)}); "
                    "use another --staging-dir or pass --restart to discard them"
                )
        else:
            write_json_atomic(path, run_config)

    def record_path(self, name: str) -> Path:
        return self.items_dir / f"{item_key(name)}.json"

    def episode_path(self, name: str, index: int) -> Path:
        return self.items_dir / f"{item_key(name)}.e{index}.npz"

    def record_names(self) -> list[Path]:
        """The record files staged (one per item done)."""
        return sorted(self.items_dir.glob("*.json")) if self.items_dir.is_dir() else []

    def is_done(self, name: str, staged_for: dict | None = None) -> bool:
        """Whether the item has a record, made (when ``staged_for`` is given) from the same input."""
        path = self.record_path(name)
        if not path.is_file():
            return False
        return staged_for is None or json.loads(path.read_text()).get("staged_for") == staged_for

    def forget(self, name: str) -> None:
        """Remove an item's record and episode files (its input changed, or nothing came of it)."""
        self.record_path(name).unlink(missing_ok=True)
        for path in self.items_dir.glob(f"{item_key(name)}.e*.npz*"):
            path.unlink()

    def discard(self, names: list[str]) -> None:
        """Forget the items ``names``; once no item is staged, remove the folder itself."""
        for name in names:
            self.forget(name)
        if self.record_names() or not self.root.is_dir():
            return
        for path in (self.root / RUN_CONFIG_FILE, *self.items_dir.glob("*")):
            if path.is_file():
                path.unlink()
        for folder in (self.items_dir, self.root):
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()

    def save_episode(self, item_name: str, index: int, ep: ProcessedEpisode) -> dict:
        """Stage episode ``index`` of an item (one file per episode, so a long bag is never held
        in memory whole); returns its metadata for the item's record."""
        num, height, width = ep.traversable.shape
        arrays = {
            "rgb": ep.rgb,
            "mask": np.packbits(ep.traversable.reshape(num, -1), axis=1),
            "positions": ep.positions,
            "yaws": ep.yaws,
        }
        _atomic_write_bytes(self.episode_path(item_name, index), lambda fh: np.savez_compressed(fh, **arrays))
        steps = ep.step_lengths()
        meta = {
            "name": ep.name,
            "num_frames": num,
            "height": height,
            "width": width,
            "source": ep.source,
            "distance_m": float(steps.sum()),
            "steps": int(len(steps)),
        }
        time_steps = ep.time_steps()
        if time_steps is not None and len(
            time_steps
        ):  # the source's timing of the kept frames (manifest "time_spacing")
            meta.update(
                duration_s=float(time_steps.sum()),
                min_step_s=float(time_steps.min()),
                max_step_s=float(time_steps.max()),
            )
        return meta

    def save_record(self, record: dict) -> dict:
        """Write an item's record, after all its episodes: this marks the item as done."""
        write_json_atomic(self.record_path(record["name"]), record)
        return record

    def load_record(self, name: str) -> dict:
        return json.loads(self.record_path(name).read_text())

    def load_episode(self, record: dict, index: int) -> ProcessedEpisode:
        meta = record["episodes"][index]
        with np.load(self.episode_path(record["name"], index)) as data:
            num, height, width = meta["num_frames"], meta["height"], meta["width"]
            bits = np.unpackbits(data["mask"], axis=1, count=height * width)
            return ProcessedEpisode(
                name=meta["name"],
                rgb=data["rgb"],
                traversable=bits.reshape(num, height, width).astype(bool),
                positions=data["positions"],
                yaws=data["yaws"],
                source=meta["source"],
            )
