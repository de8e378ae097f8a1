"""``safernav-convert merge``: combine the shards of a sharded conversion into one dataset.

Shards ``0/n .. n-1/n`` hold contiguous blocks of the global episode order, so aggregating them in
shard order (with LeRobot's ``lerobot.datasets.aggregate.aggregate_datasets``) reproduces the
dataset a single-machine run writes: same episodes, same order, same train/val ranges.

The checks name the shard at fault: every shard must come from the same options and item list
(``run_config``), and each index 0..n-1 must appear exactly once. When the metric waypoint
spacing is measured ("auto"), every shard measured its own; the merged dataset records the
frame-weighted global value, and the shards are presented to the aggregation through lightweight
views (symlinks plus a patched ``meta/info.json``) so LeRobot's feature-equality check passes
without modifying the shards.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import tempfile
from pathlib import Path

from dataset_conversion.staging import _differences
from dataset_conversion.writer import finalize_metadata, incomplete_path, read_manifest
from lerobot_safernav import schema


class ShardMismatchError(ValueError):
    """The shards given to merge do not form one complete conversion."""


def _check_shards(roots: list[Path], manifests: list[dict]) -> list[int]:
    """Validate the shard set; returns the positions of ``roots`` sorted by shard index."""
    base = manifests[0]
    for root, manifest in zip(roots[1:], manifests[1:], strict=True):
        if manifest["run_config_sha256"] != base["run_config_sha256"]:
            diffs = _differences(base["run_config"], manifest["run_config"])
            raise ShardMismatchError(
                f"{root}: converted with other options than {roots[0]} ({'; '.join(diffs)})"
            )
    count = base["shard"]["count"]
    seen: dict[int, Path] = {}
    for root, manifest in zip(roots, manifests, strict=True):
        index = manifest["shard"]["index"]
        if index in seen:
            raise ShardMismatchError(f"{root}: shard {index}/{count} given twice (also {seen[index]})")
        seen[index] = root
    missing = sorted(set(range(count)) - set(seen))
    if missing:
        raise ShardMismatchError(
            f"shards {missing} of {count} are missing (got {sorted(seen)} from {[str(r) for r in roots]})"
        )
    order = sorted(range(len(roots)), key=lambda i: manifests[i]["shard"]["index"])
    position = 0
    for i in order:
        shard = manifests[i]["shard"]
        if shard["first_item_position"] != position:
            raise ShardMismatchError(
                f"{roots[i]}: shard {shard['index']} starts at item {shard['first_item_position']}, expected {position}"
            )
        position += len(shard["items"])
    if position != base["run_config"]["num_items"]:
        raise ShardMismatchError(
            f"the shards hold {position} items, the conversion has {base['run_config']['num_items']}"
        )
    return order


def _global_spacing(manifests: list[dict]) -> dict:
    spacing = copy.deepcopy(manifests[0]["metric_waypoint_spacing"])
    distance = sum(m["metric_waypoint_spacing"]["distance_m"] for m in manifests)
    steps = sum(m["metric_waypoint_spacing"]["steps"] for m in manifests)
    spacing.update(distance_m=distance, steps=steps, measured_m_per_step=distance / steps)
    if spacing["mode"] == "auto":
        spacing["value"] = distance / steps
    return spacing


def _view_with_spacing(shard_root: Path, view_root: Path, spacing: float) -> Path:
    """A folder that looks like ``shard_root`` (file symlinks) with the pose spacing set to ``spacing``."""
    for path in shard_root.rglob("*"):
        if path.is_dir() or path.relative_to(shard_root).as_posix() == "meta/info.json":
            continue
        target = view_root / path.relative_to(shard_root)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(path.resolve(), target)
    info = json.loads((shard_root / "meta/info.json").read_text())
    info["features"][schema.POSE_KEY]["info"]["metric_waypoint_spacing"] = spacing
    (view_root / "meta").mkdir(parents=True, exist_ok=True)
    (view_root / "meta/info.json").write_text(json.dumps(info, indent=4))
    return view_root


def _shard_spacing(root: Path) -> float:
    info = json.loads((root / "meta/info.json").read_text())
    return schema.metric_waypoint_spacing_of(info["features"], str(root))


def merge_shards(
    shard_roots: list[str | Path],
    output: str | Path,
    *,
    repo_id: str = "local/safernav_huron",
    overwrite: bool = False,
) -> dict:
    """Aggregate complete shard datasets into one dataset at ``output``; returns its manifest."""
    from lerobot.datasets.aggregate import aggregate_datasets

    roots = [Path(r) for r in shard_roots]
    if not roots:
        raise ShardMismatchError("no shards given")
    output = Path(output)
    if output.exists() and not overwrite:
        raise FileExistsError(f"{output} exists; pass --overwrite to replace it")
    manifests = [read_manifest(r) for r in roots]
    order = _check_shards(roots, manifests)
    roots = [roots[i] for i in order]
    manifests = [manifests[i] for i in order]
    spacing = _global_spacing(manifests)
    tmp = incomplete_path(output)
    if tmp.exists():
        shutil.rmtree(tmp)
    with tempfile.TemporaryDirectory(
        prefix="safernav-merge-", dir=output.parent if output.parent.exists() else None
    ) as views:
        sources = [
            root
            if _shard_spacing(root) == spacing["value"]
            else _view_with_spacing(root, Path(views) / f"shard{i}", spacing["value"])
            for i, root in enumerate(roots)
        ]
        aggregate_datasets(
            repo_ids=[f"{repo_id}_shard{i}" for i in range(len(roots))],
            aggr_repo_id=repo_id,
            roots=sources,
            aggr_root=tmp,
        )
    merged = copy.deepcopy(manifests[0])
    items, index = [], 0
    for manifest in manifests:
        for record in manifest["items"]:
            for ep in record.get("episodes", []):
                ep["episode_index"] = index
                index += 1
            items.append(record)
    merged["items"] = items
    merged["metric_waypoint_spacing"] = spacing
    merged["issues"] = manifests[0].get("issues_before_conversion", []) + [
        i for rec in items for i in rec.get("issues", [])
    ]
    merged["shard"] = {"merged_from": [str(r) for r in roots], "count": len(roots)}
    merged["totals"] = {}
    finalize_metadata(tmp, merged)
    if output.exists():
        shutil.rmtree(output)
    os.replace(tmp, output)
    return merged
