"""The conversion run: list items, split, shard, convert (in parallel, resumably), write.

:func:`run_conversion` is what ``safernav-convert vint|bags|lerobot`` calls:

0. check everything that can be checked before any work: the options (frame size, context size,
   split share, workers), that the output folder does not exist (unless ``--overwrite``), and the
   source's own options against its inputs (``DataSource.prepare``: e.g. the bags' topics);
1. list the source's items (deterministic order) and assign the train/val split (``splits``);
2. order them train-first and keep this shard's contiguous block (``--shard i/n``);
3. convert every item not yet staged from its current input (``staging``: an item's record names
   the fingerprint of its input's files, so a replaced input is converted again) - in this process
   or in ``--num-workers`` spawned worker processes, each with its own segmenter - and stage it
   atomically;
4. write the LeRobotDataset from the staged items in order (``writer``), recording where the masks
   come from (``mask_source``), then remove the default staging folder (``--keep-staging`` keeps it).

An interrupted run (Ctrl-C, a crash, a killed machine) is resumed by running the same command
again: staged items are reused, the rest converted, and the dataset written exactly as an
uninterrupted run would (so the staging folder is kept until the dataset is complete; an explicit
``--staging-dir``, which shards may share, is never removed). A run that converts no episode
leaves no staged item behind (nothing is worth resuming), so the corrected command starts afresh. With ``--shard i/n`` the output is one shard; ``safernav-convert merge``
combines the shards with LeRobot's ``aggregate_datasets``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import multiprocessing
import shutil
import signal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from dataset_conversion.pipeline import DROP_REASONS, FrameOptions, convert_item
from dataset_conversion.sources import DataSource, Issue, SourceError, SourceItem
from dataset_conversion.splits import VAL, assign_splits, episode_order, shard_slice
from dataset_conversion.staging import Staging, input_fingerprint
from dataset_conversion.writer import MANIFEST_FORMAT, NothingToWriteError, write_dataset
from lerobot_safernav.segmentation.base import ADE20K_TRAVERSABLE_IDS, DEFAULT_ONEFORMER_ID
from lerobot_safernav.segmentation.segmenters import make_segmenter, mask_source_of_provenance

logger = logging.getLogger(__name__)

SACSON_METRIC_WAYPOINT_SPACING = 0.255  # ViNT data_config.yaml, sacson


class SimulatedInterruption(RuntimeError):
    """Raised by the ``interrupt_after_items`` test hook."""


@dataclass
class SegmenterOptions:
    spec: str = f"oneformer:{DEFAULT_ONEFORMER_ID}"
    revision: str | None = None
    device: str | None = None
    batch_size: int = 8
    class_ids: tuple[int, ...] = ADE20K_TRAVERSABLE_IDS

    def build(self):
        return make_segmenter(
            self.spec,
            revision=self.revision,
            device=self.device,
            batch_size=self.batch_size,
            class_ids=self.class_ids,
        )


@dataclass
class RunOptions:
    output: Path
    repo_id: str = "local/safernav_huron"
    staging_dir: Path | None = None
    segmenter: SegmenterOptions = field(default_factory=SegmenterOptions)
    frames: FrameOptions = field(default_factory=FrameOptions)
    val_fraction: float = 0.1
    seed: int = 0
    metric_waypoint_spacing: float | None = None  # None = measured from the poses ("auto")
    robot_type: str = "sacson"
    storage: str = "image"  # lerobot_safernav.schema.STORAGE_FORMATS: PNG in parquet, or lossless video
    license: str | None = "mit"
    num_workers: int = 0
    shard: tuple[int, int] = (0, 1)
    overwrite: bool = False
    keep_staging: bool = False  # keep the default OUTPUT.staging folder after a successful run
    interrupt_after_items: int | None = None  # test hook: raise SimulatedInterruption after k items

    def __post_init__(self) -> None:
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"--val-fraction must be in [0, 1), got {self.val_fraction}")
        if self.num_workers < 0:
            raise ValueError(f"--num-workers must be >= 0, got {self.num_workers}")

    def check_output(self) -> None:
        """Raise FileExistsError when the output folder exists and may not be replaced."""
        if Path(self.output).exists() and not self.overwrite:
            raise FileExistsError(f"{self.output} exists; pass --overwrite to replace it")

    def resolved_staging_dir(self) -> Path:
        if self.staging_dir is not None:
            return Path(self.staging_dir)
        output = Path(self.output)
        return output.with_name(output.name + ".staging")


def output_fps(source: DataSource) -> int:
    """Frames per second of the written dataset (:attr:`DataSource.output_fps`): the bags' sampling rate,
    else ViNT's 4 Hz (trajectory folders are already sampled at it; LeRobotDataset sources are resampled to it)."""
    return int(source.output_fps)


def _order_digest(items: list[SourceItem]) -> str:
    return hashlib.sha256("\n".join(it.name for it in items).encode()).hexdigest()


def _segmenter_identity(options: RunOptions, provenance: dict) -> dict:
    """What identifies the masks: backend, class ids, weights revision, and the model id when it is a
    Hub id (a local folder is identified by its weights hash, so machines may store it anywhere)."""
    model_id = provenance.get("model_id")
    if model_id is not None and Path(model_id).exists():
        model_id = Path(model_id).name
    return {
        "spec_kind": options.segmenter.spec.partition(":")[0],
        "class_ids": list(options.segmenter.class_ids),
        "model_id": model_id,
        "revision": provenance.get("revision"),
    }


def run_config(
    source: DataSource, options: RunOptions, segmenter_provenance: dict | None, ordered: list[SourceItem]
) -> dict[str, Any]:
    """Everything the staged items and the dataset depend on (not workers/shard/paths of outputs).

    A resumed run or a shard to be merged must match it; absolute source paths are left out so
    machines holding the data under different paths produce mergeable shards."""
    described = {k: v for k, v in source.describe().items() if k not in ("root", "paths")}
    return {
        "format_version": MANIFEST_FORMAT,
        "source": described,
        "segmenter": _segmenter_identity(options, segmenter_provenance or {}),
        "frames": options.frames.to_dict(),
        "fps": output_fps(source),
        "split": {"val_fraction": options.val_fraction, "seed": options.seed},
        "metric_waypoint_spacing": options.metric_waypoint_spacing
        if options.metric_waypoint_spacing is not None
        else "auto",
        "robot_type": options.robot_type,
        "storage": options.storage,
        "items_sha256": _order_digest(ordered),
        "num_items": len(ordered),
    }


# What staged items depend on; the split is kept per item (its record's ``staged_for``), and the
# write-time options (spacing, robot type, storage) and the item list may change on a resume.
STAGED_CONFIG_KEYS = ("format_version", "source", "segmenter", "frames", "fps")


def staged_config(config: dict[str, Any]) -> dict[str, Any]:
    """The part of :func:`run_config` that a staging folder's items must match."""
    return {key: config[key] for key in STAGED_CONFIG_KEYS}


# ---- worker side ---------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _init_worker(
    source: DataSource, segmenter_options: SegmenterOptions, frame_options: FrameOptions, staging_root: str
) -> None:
    import torch

    # Ctrl-C reaches every process of the terminal: the main process stops the pool and says how
    # to resume, so the workers ignore it instead of printing a traceback each.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)  # N workers on N cores: one intra-op thread each
    _WORKER.update(
        source=source,
        segmenter=segmenter_options.build(),
        frames=frame_options,
        staging=Staging(staging_root),
    )


def convert_and_stage(
    source: DataSource,
    item: SourceItem,
    staged_for: dict,
    segmenter,
    frames: FrameOptions,
    staging: Staging,
) -> dict:
    """Convert one item and stage it (``staged_for``: its input fingerprint and split); problems
    become the record's issues, never exceptions."""
    staging.forget(item.name)  # what an earlier input of this name left
    episodes: list[dict] = []

    def stage(index: int, episode) -> None:
        episodes.append(staging.save_episode(item.name, index, episode))

    tally = None  # an item that fails as a whole has no frame count
    try:
        issues, tally = convert_item(source, item, segmenter, frames, stage)
    except SourceError as err:
        issues = [Issue.of(item.name, err)]
    record = {
        "name": item.name,
        "path": item.path,
        "split": staged_for["split"],
        "staged_for": staged_for,
        "status": "converted" if episodes else "skipped",
        "episodes": episodes,
        "issues": [i.to_dict() for i in issues],
        "frames": tally.to_dict() if tally else None,
    }
    return staging.save_record(record)


def _worker_task(args: tuple[SourceItem, dict]) -> dict:
    item, staged_for = args
    w = _WORKER
    return convert_and_stage(w["source"], item, staged_for, w["segmenter"], w["frames"], w["staging"])


# ---- main side -------------------------------------------------------------------------------


def _convert_pending(
    source: DataSource,
    pending: list[tuple[SourceItem, dict]],
    options: RunOptions,
    staging: Staging,
    segmenter,
) -> None:
    done = 0
    with tqdm(total=len(pending), desc="convert items", unit="item") as bar:
        if options.num_workers <= 0:
            for item, staged_for in pending:
                convert_and_stage(source, item, staged_for, segmenter, options.frames, staging)
                done += 1
                bar.update()
                if options.interrupt_after_items is not None and done >= options.interrupt_after_items:
                    raise SimulatedInterruption(f"interrupted after {done} items (test hook)")
            return
        # spawn, not fork: CUDA and the tokenizer/torch thread pools do not survive a fork
        ctx = multiprocessing.get_context("spawn")
        initargs = (source, options.segmenter, options.frames, str(staging.root))
        with ctx.Pool(options.num_workers, initializer=_init_worker, initargs=initargs) as pool:
            for _record in pool.imap(_worker_task, pending, chunksize=1):
                done += 1
                bar.update()
                if options.interrupt_after_items is not None and done >= options.interrupt_after_items:
                    pool.terminate()
                    raise SimulatedInterruption(f"interrupted after {done} items (test hook)")


def _release_cuda_cache() -> None:
    import torch

    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.empty_cache()


def plan(source: DataSource, options: RunOptions) -> tuple[list[SourceItem], dict[str, str], list[Issue]]:
    """(all items in episode order, their splits, issues found while splitting)."""
    items = source.list_items()
    names = [it.name for it in items]
    if len(set(names)) != len(names):
        raise ValueError("source items must have unique names")
    assignment, issues = assign_splits(items, source.predefined_splits(), options.val_fraction, options.seed)
    return episode_order(items, assignment), assignment, issues


def run_conversion(source: DataSource, options: RunOptions) -> dict:
    """Convert ``source`` (one shard of it) to a SAFER-Nav LeRobotDataset at ``options.output``.

    Returns the manifest written to ``meta/safernav_conversion.json`` (summary, issues, provenance).
    Every check that needs no conversion (the module docstring's step 0) comes first.
    """
    options.check_output()
    source.prepare()
    ordered, assignment, split_issues = plan(source, options)
    num_val = sum(assignment[it.name] == VAL for it in ordered)
    shard_index, shard_count = options.shard
    mine = shard_slice(ordered, shard_index, shard_count)
    if not mine:
        raise ValueError(f"shard {shard_index}/{shard_count} is empty: only {len(ordered)} items to convert")
    staging = Staging(options.resolved_staging_dir())
    # Built here for its provenance (the resolved revision) and used when converting serially;
    # with workers each builds its own, so this copy is released before they start.
    segmenter = options.segmenter.build()
    provenance = segmenter.provenance()
    if options.num_workers > 0:
        segmenter = None
        _release_cuda_cache()
    config = run_config(source, options, provenance, ordered)
    mask_source = mask_source_of_provenance(provenance, model_id=config["segmenter"]["model_id"])
    staging.open(staged_config(config))
    fingerprints: dict[str, str] = {}  # items of a LeRobotDataset share one root
    staged_for = {}
    for it in mine:
        if it.path not in fingerprints:
            fingerprints[it.path] = input_fingerprint(it.path)
        staged_for[it.name] = {"input": fingerprints[it.path], "split": assignment[it.name]}
    pending = [(it, staged_for[it.name]) for it in mine if not staging.is_done(it.name, staged_for[it.name])]
    logger.info(
        "%d items in shard %d/%d, %d already staged",
        len(mine),
        shard_index,
        shard_count,
        len(mine) - len(pending),
    )
    if pending:
        _convert_pending(source, pending, options, staging, segmenter)
    # the fingerprints hold modification times: kept in the staging, not in the manifest
    records = [{k: v for k, v in staging.load_record(it.name).items() if k != "staged_for"} for it in mine]
    manifest = {
        "format_version": MANIFEST_FORMAT,
        "run_config": config,
        "run_config_sha256": hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest(),
        "source": source.describe(),
        "segmenter": provenance,
        "fps": output_fps(source),
        "license": options.license,
        "image": {
            "preprocessing": "ViNT centre crop to 4:3, RGB resized with PIL bicubic, masks with nearest"
            if options.frames.image_size
            else "ViNT centre crop to 4:3, native resolution"
        },
        "frames": options.frames.to_dict(),
        "split": {
            "method": "vint data_splits" if source.predefined_splits() is not None else "seeded sha256 rank",
            "seed": options.seed,
            "val_fraction": options.val_fraction,
            "items": len(ordered),
            "val_items": num_val,
            "realized_val_fraction": num_val / len(ordered) if ordered else 0.0,
        },
        "shard": {
            "index": shard_index,
            "count": shard_count,
            "items": [it.name for it in mine],
            "first_item_position": ordered.index(mine[0]),
        },
        "issues_before_conversion": [i.to_dict() for i in split_issues],
    }
    try:
        manifest = write_dataset(
            Path(options.output),
            records,
            staging,
            manifest,
            repo_id=options.repo_id,
            robot_type=options.robot_type,
            fixed_spacing=options.metric_waypoint_spacing,
            mask_source=mask_source,
            storage=options.storage,
            overwrite=options.overwrite,
        )
    except NothingToWriteError:
        if not any(rec["episodes"] for rec in records):
            staging.discard([it.name for it in mine])  # nothing worth resuming
        raise
    if options.staging_dir is None and not options.keep_staging:
        shutil.rmtree(staging.root)  # the dataset is complete; nothing is left to resume
    return manifest


def _dropped_text(dropped: dict[str, int]) -> str:
    return (
        ", ".join(f"{dropped[reason]} {text}" for reason, text in DROP_REASONS.items() if dropped.get(reason))
        or "none"
    )


def _dropped_frame_lines(manifest: dict) -> list[str]:
    """The dropped-frame total, then one line per input that lost frames (and per failed input)."""
    totals = manifest["totals"]
    dropped = totals.get("dropped_frames", {})
    lines = [
        f"frames dropped: {sum(dropped.values())} of {totals.get('input_frames', 0)} input frames "
        f"({_dropped_text(dropped)})"
    ]
    for rec in manifest["items"]:
        tally = rec.get("frames")
        if tally is None:
            lines.append(f"  - {rec['name']}: not read (see the issues)")
        elif sum(tally["dropped"].values()):
            lines.append(
                f"  - {rec['name']}: kept {tally['kept']} of {tally['input']} frames; dropped {_dropped_text(tally['dropped'])}"
            )
    return lines


def _split_line(split: dict) -> str:
    """The validation split as made: with few items the fraction asked for cannot be met, so say so."""
    items, val = split.get("items", 0), split.get("val_items", 0)
    realized, asked = split.get("realized_val_fraction", 0.0), split.get("val_fraction", 0.0)
    line = f"validation split: {val} of {items} items ({realized:.0%}; {split['method']}"
    if split["method"] != "vint data_splits":
        line += f", --val-fraction {asked:g}"
        if abs(realized - asked) > 0.01 and asked > 0:
            line += f"; {items} items cannot give {asked:.0%}: one validation item needs at least {math.ceil(1 / asked)}"
    return line + ")"


def _time_line(spacing: dict) -> str:
    if spacing.get("mean_s") is None:
        return f"time spacing: unknown ({spacing.get('note', 'no timestamps')}; target {spacing['target_s']:.4f} s/step)"
    return (
        f"time spacing: mean {spacing['mean_s']:.4f} s/step (target {spacing['target_s']:.4f}), "
        f"steps {spacing['min_step_s']:.4f}..{spacing['max_step_s']:.4f} s, max deviation {spacing['max_abs_deviation_s']:.4f} s "
        f"over {spacing['steps']} steps"
    )


def format_summary(manifest: dict) -> str:
    """Human-readable end-of-run summary: counts, frames dropped per input and why, the realized split,
    spacing in metres and seconds, bytes per frame, every issue with its file."""
    totals = manifest["totals"]
    spacing = manifest["metric_waypoint_spacing"]
    items = manifest["items"]
    skipped = [r for r in items if r["status"] == "skipped"]
    lines = [
        f"items: {len(items)} ({len(items) - len(skipped)} converted, {len(skipped)} skipped); "
        f"episodes: {totals['episodes']} (train {totals['train_episodes']}, val {totals['val_episodes']}); frames: {totals['frames']}",
        *_dropped_frame_lines(manifest),
        _split_line(manifest["split"]),
        f"metric waypoint spacing: {spacing['value']:.4f} m/step ({spacing['mode']}; measured {spacing['measured_m_per_step']:.4f} "
        f"over {spacing['steps']} steps)",
    ]
    if "time_spacing" in manifest:
        lines.append(_time_line(manifest["time_spacing"]))
    if (manifest.get("mask_source") or {}).get("placeholder"):
        lines.append("masks: PLACEHOLDERS (--segmenter none): every pixel non-traversable; not for training")
    lines += [
        "bytes per frame: "
        + ", ".join(f"{k} {v:.0f}" for k, v in manifest.get("bytes_per_frame", {}).items()),
        f"issues: {len(manifest['issues'])}",
    ]
    lines += [f"  - {i['file']}: {i['reason']}" for i in manifest["issues"]]
    return "\n".join(lines)
