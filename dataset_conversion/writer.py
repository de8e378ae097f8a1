"""Writing the LeRobotDataset v3 and its provenance metadata.

Frames are written only through :func:`lerobot_safernav.schema.create_dataset` and
:func:`lerobot_safernav.schema.write_episode` (RGB and masks as lossless PNG, poses, and the
``action`` labels computed from the poses). On top of LeRobot's own files the dataset gets:

* ``meta/info.json`` ``splits``: ``{"train": "0:N", "val": "N:M"}`` (episodes are ordered so), and
  the mask source (``features["observation.mask"]["info"]["mask_source"]``, see
  :func:`lerobot_safernav.schema.mask_source_record`): backend, model id, revision, class ids, and
  whether the masks are placeholders (``--segmenter none``);
* ``meta/splits.json``: the episode indices of each split, how the split was made, and the
  ``--dataset.eval_split`` value that makes ``lerobot-train`` hold out exactly ``val``;
* ``meta/safernav_conversion.json``: the manifest - source, segmenter id/revision/class ids, mask
  source, options, every source item with its episodes, issues and frame tally (input, kept,
  dropped by reason), totals, the measured time spacing of the kept frames, bytes per frame;
* ``README.md``: a dataset card with that provenance.

The dataset is built in ``.<name>.incomplete`` next to the output and renamed when complete, so
an output folder that exists is always a whole dataset.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from dataset_conversion.pipeline import DROP_REASONS
from dataset_conversion.splits import TRAIN, VAL, lerobot_eval_split, split_ranges
from dataset_conversion.staging import Staging, write_json_atomic
from lerobot_safernav import schema

MANIFEST_FILE = "meta/safernav_conversion.json"
SPLITS_FILE = "meta/splits.json"
MANIFEST_FORMAT = 1
# The source kinds of ROS bags: ROS 1 only, ROS 2 only, a mix (sources/ros_bags.bags_kind).
BAG_KINDS = ("rosbag1", "rosbag2", "rosbag")


class NothingToWriteError(RuntimeError):
    """No episode survived conversion."""


# The fix that fits each cause of a lost input (sources.CAUSES), for the "no episode was converted" error.
NOTHING_CONVERTED_HINTS = {
    "missing_topic": "a bag lacks the image or odometry topic: set --image-topic/--odom-topic or --robot "
    "(safernav-convert bags --list-topics shows the topics)",
    "empty_input": "an input holds no messages or samples (an empty recording?): check it with "
    "safernav-convert bags --list-topics",
    "unreadable_input": "an input is damaged or truncated (an interrupted recording or copy?): copy it "
    "again or repair it (a ROS 1 bag: rosbag reindex)",
    "unreadable_image": "its frames cannot be decoded: check the image topic's encoding",
    "bad_poses": "its poses are not finite: check the odometry",
    "no_forward_motion": "the robot never moves forward along its heading: check the odometry and "
    "--ang-offset, or pass --keep-backward",
    "too_short": "the forward stretches are shorter than a training sample: lower --context-size or "
    "convert longer drives",
}
GENERIC_HINT = "fix the inputs or the options"


def nothing_converted_hints(issues: list[dict]) -> list[str]:
    """The hints of the causes among ``issues``, the most frequent first (the generic one when no
    issue has a known cause)."""
    counts: dict[str, int] = {}
    for issue in issues:
        cause = issue.get("cause", "")
        if cause in NOTHING_CONVERTED_HINTS:
            counts[cause] = counts.get(cause, 0) + 1
    order = list(NOTHING_CONVERTED_HINTS)
    causes = sorted(counts, key=lambda c: (-counts[c], order.index(c)))
    return [NOTHING_CONVERTED_HINTS[c] for c in causes] or [GENERIC_HINT]


def incomplete_path(output: Path) -> Path:
    return output.with_name(f".{output.name}.incomplete")


def column_bytes_per_frame(root: str | Path) -> dict[str, float]:
    """On-disk (compressed parquet column chunk) bytes per frame of every feature, plus the total."""
    import pyarrow.parquet as pq

    root = Path(root)
    features = list(json.loads((root / "meta/info.json").read_text())["features"])
    sizes = dict.fromkeys(features, 0)
    frames = file_bytes = 0
    for path in sorted((root / "data").rglob("*.parquet")):
        meta = pq.ParquetFile(path).metadata
        frames += meta.num_rows
        file_bytes += path.stat().st_size
        for rg in range(meta.num_row_groups):
            group = meta.row_group(rg)
            for c in range(group.num_columns):
                column = group.column(c)
                top = column.path_in_schema
                owner = max(
                    (f for f in features if top == f or top.startswith(f + ".")), key=len, default=top
                )
                sizes[owner] = sizes.get(owner, 0) + column.total_compressed_size
    if frames == 0:
        return {}
    result = {key: round(size / frames, 1) for key, size in sizes.items()}
    result["total_file_bytes"] = round(file_bytes / frames, 1)
    return result


def _episode_splits(manifest: dict) -> list[str]:
    return [rec["split"] for rec in manifest["items"] for _ in rec.get("episodes", [])]


def _fmt_table(rows: list[tuple[str, str]]) -> str:
    return "\n".join(["| | |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows])


def _mask_source_text(record: dict) -> str:
    if record.get("placeholder"):
        return "PLACEHOLDER masks (`--segmenter none`): every pixel non-traversable; not for training"
    return f"{record.get('backend')} (recorded in `meta/info.json`)"


def _count(num: int, noun: str) -> str:
    return f"{num} {noun}" if num == 1 else f"{num} {noun}s"


def converted_inputs(manifest: dict) -> str:
    """What the dataset was converted from, by source kind, with the number of inputs: "3 ROS 1 bags
    and 1 ROS 2 bag", "12 ViNT trajectory folders", "40 episodes of the LeRobotDataset `x/y`"."""
    described, items = manifest["source"], manifest["items"]
    kind = described.get("kind")
    if kind in BAG_KINDS:
        ros1 = sum(rec["path"].endswith(".bag") for rec in items)
        parts = [
            _count(ros1, "ROS 1 bag") if ros1 else "",
            _count(len(items) - ros1, "ROS 2 bag") if len(items) > ros1 else "",
        ]
        return " and ".join(p for p in parts if p)
    if kind == "vint":
        return _count(len(items), "ViNT trajectory folder")
    if kind == "lerobot":
        return f"{_count(len(items), 'episode')} of the LeRobotDataset `{described.get('repo_id')}`"
    return _count(len(items), f"{kind} input")


def input_counts(manifest: dict) -> tuple[int, int]:
    """(inputs converted, inputs skipped): an input is skipped when none of its episodes was written."""
    skipped = sum(rec["status"] == "skipped" for rec in manifest["items"])
    return len(manifest["items"]) - skipped, skipped


def card_description(manifest: dict) -> str:
    """Markdown provenance section of the dataset card."""
    seg = manifest["segmenter"]
    spacing = manifest["metric_waypoint_spacing"]
    totals = manifest["totals"]
    image = manifest["image"]
    split = manifest["split"]
    converted, skipped = input_counts(manifest)
    rows = [
        ("source", f"`{json.dumps(manifest['source'], sort_keys=True)}`"),
        ("inputs", f"{converted_inputs(manifest)}: {converted} converted, {skipped} skipped"),
        ("segmenter", f"{seg.get('backend')} `{seg.get('model_id')}`"),
        ("segmenter revision", f"`{seg.get('revision')}`"),
        ("mask source", _mask_source_text(manifest.get("mask_source") or {})),
        ("traversable class ids", f"{seg.get('class_ids')} ({seg.get('label_space')})"),
        ("frame rate", f"{manifest['fps']} Hz"),
        ("images", f"{image['width']}x{image['height']} (WxH), {image['preprocessing']}"),
        (
            "metric waypoint spacing",
            f"{spacing['value']:.4f} m/step ({spacing['mode']}; measured {spacing['measured_m_per_step']:.4f})",
        ),
        ("episodes / frames", f"{totals['episodes']} / {totals['frames']}"),
        (
            "split",
            f"train {totals['train_episodes']} / val {totals['val_episodes']} episodes ({split['method']}, seed {split['seed']})",
        ),
        (
            "skipped inputs",
            f"{skipped} of {len(manifest['items'])}; issues: {len(manifest['issues'])} (listed in `{MANIFEST_FILE}`)",
        ),
        (
            "bytes per frame",
            ", ".join(f"{k} {v:.0f}" for k, v in manifest.get("bytes_per_frame", {}).items()),
        ),
    ]
    return (
        f"SAFER-Nav training data converted from {converted_inputs(manifest)} ({converted} converted, "
        f"{skipped} skipped): {totals['episodes']} episodes, {totals['frames']} frames with binary "
        "traversability masks (`observation.mask`, 255 = traversable) made offline by semantic segmentation, "
        "world-frame poses (`pose`: x, y, yaw) and the next 5 waypoints in the robot frame (`action`, metres), "
        "written by `safernav-convert` of lerobot-safernav.\n\n"
        + _fmt_table(rows)
        + "\n\nTrain with `lerobot-train --policy.type=safernav --dataset.repo_id=<any id> --dataset.root=<this folder> "
        f"--policy.metric_waypoint_spacing={spacing['value']!r} --dataset.eval_split={split.get('lerobot_eval_split', 0.0)!r}`: "
        "the spacing must match the dataset's, and that eval split holds out exactly the validation episodes "
        "(they are the last ones; `meta/splits.json` lists them)."
    )


SOURCE_TAGS = {"vint": "vint-trajectories", "lerobot": "lerobot-dataset"} | dict.fromkeys(BAG_KINDS, "rosbag")
# Only a source that names SACSoN (the Hub's lerobot/berkeley_gnm_sac_son) links SACSoN's pages.
SACSON_LINKS = {
    "url": "https://sites.google.com/view/SACSoN-review",
    "paper": "https://arxiv.org/abs/2306.01874",
}


def _names_sacson(described: dict) -> bool:
    return "sac_son" in str(described.get("repo_id", "")).lower().replace("sacson", "sac_son")


def write_card(root: Path, manifest: dict) -> None:
    from lerobot.datasets.io_utils import load_info
    from lerobot.datasets.utils import create_lerobot_dataset_card

    described = manifest["source"]
    tags = ["safernav", "navigation", "traversability", SOURCE_TAGS.get(described.get("kind"), "conversion")]
    links = SACSON_LINKS if _names_sacson(described) else {}
    card = create_lerobot_dataset_card(
        tags=tags + (["sacson"] if links else []),
        dataset_info=load_info(root),
        license=manifest.get("license"),
        dataset_description=card_description(manifest),
        **links,
    )
    card.save(str(root / "README.md"))


def finalize_metadata(root: Path, manifest: dict) -> dict:
    """Write splits, manifest (with bytes per frame) and card into the dataset at ``root``."""
    from lerobot.datasets.io_utils import load_info, write_info

    episode_splits = _episode_splits(manifest)
    info = load_info(root)
    if info.total_episodes != len(episode_splits):
        raise RuntimeError(
            f"{root}: info.json has {info.total_episodes} episodes, the manifest {len(episode_splits)}"
        )
    info.splits = split_ranges(episode_splits)
    write_info(info, root)
    num_val = episode_splits.count(VAL)
    manifest["split"]["lerobot_eval_split"] = lerobot_eval_split(len(episode_splits), num_val)
    write_json_atomic(
        root / SPLITS_FILE,
        {
            TRAIN: [i for i, s in enumerate(episode_splits) if s == TRAIN],
            VAL: [i for i, s in enumerate(episode_splits) if s == VAL],
            **manifest["split"],
            "unit": "source item (trajectory folder / bag / source episode); all episodes of an item share its split",
        },
    )
    manifest["totals"] = {
        **manifest.get("totals", {}),
        "episodes": len(episode_splits),
        "frames": int(info.total_frames),
        "train_episodes": len(episode_splits) - num_val,
        "val_episodes": num_val,
        **frame_totals(manifest["items"]),
    }
    manifest["time_spacing"] = measured_time_spacing(manifest["items"], manifest["fps"])
    manifest["bytes_per_frame"] = column_bytes_per_frame(root)
    write_json_atomic(root / MANIFEST_FILE, manifest)
    write_card(root, manifest)
    return manifest


def frame_totals(records: list[dict]) -> dict:
    """Input frames and dropped frames by reason, summed over the items whose frames were counted."""
    tallies = [rec["frames"] for rec in records if rec.get("frames")]
    dropped = {reason: sum(t["dropped"].get(reason, 0) for t in tallies) for reason in DROP_REASONS}
    return {
        "input_frames": sum(t["input"] for t in tallies),
        "dropped_frames": {k: v for k, v in dropped.items() if v},
    }


def measured_time_spacing(records: list[dict], fps: float) -> dict:
    """Source-time spacing of consecutive kept frames over all episodes: the mean step and the largest
    deviation of a step from 1/fps (None when the source has no timestamps, e.g. ViNT folders)."""
    episodes = [ep for rec in records for ep in rec.get("episodes", []) if "duration_s" in ep]
    target = 1.0 / fps
    if not episodes:
        return {
            "target_s": target,
            "mean_s": None,
            "max_abs_deviation_s": None,
            "steps": 0,
            "note": "the source has no timestamps",
        }
    steps = sum(ep["steps"] for ep in episodes)
    deviation = max(max(abs(ep["min_step_s"] - target), abs(ep["max_step_s"] - target)) for ep in episodes)
    return {
        "target_s": target,
        "mean_s": sum(ep["duration_s"] for ep in episodes) / steps,
        "max_abs_deviation_s": deviation,
        "steps": steps,
        "min_step_s": min(ep["min_step_s"] for ep in episodes),
        "max_step_s": max(ep["max_step_s"] for ep in episodes),
    }


def _remove_empty_dirs(folder: Path) -> None:
    if not folder.is_dir():
        return
    for sub in sorted(folder.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        if sub.is_dir() and not any(sub.iterdir()):
            sub.rmdir()
    if not any(folder.iterdir()):
        folder.rmdir()


def measured_spacing(records: list[dict]) -> tuple[float, float, int]:
    """(metres per step, total metres, total steps) over all episodes of ``records``."""
    distance = sum(ep["distance_m"] for rec in records for ep in rec.get("episodes", []))
    steps = sum(ep["steps"] for rec in records for ep in rec.get("episodes", []))
    return (distance / steps if steps else float("nan")), distance, steps


def _count_dropped_episode(record: dict, num_frames: int) -> None:
    tally = record.get("frames")
    if tally:
        tally["kept"] -= num_frames
        tally["dropped"]["frame_size_mismatch"] = tally["dropped"].get("frame_size_mismatch", 0) + num_frames


def _drop_mismatched_sizes(records: list[dict]) -> tuple[int, int] | None:
    """All episodes must share one frame size (``--image-size native`` can differ): keep the first
    episode's size, turn the others into issues. Returns (height, width)."""
    shape = None
    for rec in records:
        kept = []
        for ep in rec.get("episodes", []):
            size = (ep["height"], ep["width"])
            shape = shape or size
            if size == shape:
                kept.append(ep)
            else:
                rec.setdefault("issues", []).append(
                    {
                        "item": rec["name"],
                        "file": ep["source"],
                        "reason": f"frame size {size[0]}x{size[1]} differs from the dataset's {shape[0]}x{shape[1]} (use --image-size WxH)",
                    }
                )
                _count_dropped_episode(rec, ep["num_frames"])
        rec["episodes"] = kept
    return shape


def write_dataset(
    output: Path,
    records: list[dict],
    staging: Staging,
    manifest: dict,
    *,
    repo_id: str,
    robot_type: str,
    fixed_spacing: float | None,
    mask_source: dict,
    overwrite: bool = False,
    storage: str = schema.DEFAULT_STORAGE,
) -> dict:
    """Write the episodes of ``records`` (in order) to a new LeRobotDataset at ``output``; ``mask_source``
    (:func:`lerobot_safernav.schema.mask_source_record`) goes into its ``meta/info.json`` and the manifest."""
    output = Path(output)
    if output.exists() and not overwrite:
        raise FileExistsError(f"{output} exists; pass --overwrite to replace it")
    shape = _drop_mismatched_sizes(records)
    if shape is None:
        issues = manifest.get("issues_before_conversion", []) + [
            i for rec in records for i in rec.get("issues", [])
        ]
        listing = "".join(f"\n  - {i['file']}: {i['reason']}" for i in issues[:20])
        first = f"; the first: {issues[0]['file']}: {issues[0]['reason']}" if issues else ""
        raise NothingToWriteError(
            f"no episode was converted from {len(records)} items ({len(issues)} issues{first}); "
            f"{'; '.join(nothing_converted_hints(issues))}{listing}"
        )
    height, width = shape
    per_step, distance, steps = measured_spacing(records)
    spacing = fixed_spacing if fixed_spacing is not None else per_step
    if not np.isfinite(spacing) or spacing <= 0:
        raise NothingToWriteError(
            f"cannot record a metric waypoint spacing of {spacing} m (the poses never move); pass --metric-waypoint-spacing"
        )
    manifest["metric_waypoint_spacing"] = {
        "mode": "fixed" if fixed_spacing is not None else "auto",
        "value": float(spacing),
        "measured_m_per_step": float(per_step),
        "distance_m": float(distance),
        "steps": int(steps),
    }
    manifest["image"] = {**manifest["image"], "height": int(height), "width": int(width)}
    tmp = incomplete_path(output)
    if tmp.exists():
        shutil.rmtree(tmp)  # left by an interrupted write: the staging has everything to redo it
    manifest["mask_source"] = dict(mask_source)
    dataset = schema.create_dataset(
        repo_id,
        tmp,
        height=height,
        width=width,
        fps=manifest["fps"],
        metric_waypoint_spacing=spacing,
        mask_source=mask_source,
        robot_type=robot_type,
        storage=storage,
    )
    total = sum(len(rec["episodes"]) for rec in records)
    index = 0
    with tqdm(total=total, desc="write episodes", unit="ep") as bar:
        for rec in records:
            for j, ep_meta in enumerate(rec["episodes"]):
                ep = staging.load_episode(rec, j)
                schema.write_episode(dataset, ep.rgb, ep.traversable, ep.positions, ep.yaws, source=ep.source)
                ep_meta["episode_index"] = index
                index += 1
                bar.update()
    dataset.finalize()
    _remove_empty_dirs(tmp / "images")  # LeRobot's per-frame PNG scratch space, emptied by save_episode
    manifest["items"] = records
    manifest["issues"] = manifest.get("issues_before_conversion", []) + [
        i for rec in records for i in rec.get("issues", [])
    ]
    finalize_metadata(tmp, manifest)
    if output.exists():
        shutil.rmtree(output)
    os.replace(tmp, output)
    return manifest


def read_manifest(root: str | Path) -> dict[str, Any]:
    path = Path(root) / MANIFEST_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: '{root}' was not written by safernav-convert")
    return json.loads(path.read_text())
