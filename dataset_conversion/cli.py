"""``safernav-convert``: HuRoN/SACSoN -> a SAFER-Nav LeRobotDataset v3 with traversability masks.

Sub-commands::

    safernav-convert vint ROOT --output OUT [--data-splits ROOT/../data_splits/sacson]
    safernav-convert bags BAG_OR_DIR... --output OUT [--robot NAME] [--image-topic ...] [--odom-topic ...]
    safernav-convert bags --list-topics BAG...  # ROS 1 .bag files or ROS 2 bag folders (sqlite3, MCAP)
    safernav-convert lerobot REPO_ID [--root DIR] --output OUT [--image-key ...] [--position-field ...]
    safernav-convert merge SHARD... --output OUT
    safernav-convert tiny-model DIR            # a tiny random OneFormer, to try everything offline
    safernav-convert sim-bag BAG [--robot turtlebot4] [--seconds 120]   # a simulated drive, as a bag

Common conversion options: ``--segmenter`` (default OneFormer ``shi-labs/oneformer_ade20k_swin_large``;
``none`` writes placeholder masks, every pixel non-traversable), ``--class-ids 3,13,29``, ``--device``,
``--batch-size``, ``--image-size 128x96|WxH|native``, ``--val-fraction``/``--seed``, ``--num-workers``,
``--shard i/n``, ``--staging-dir``, ``--keep-staging``, ``--metric-waypoint-spacing auto|METRES``,
``--keep-backward``. Every source is cut where the robot does not move forward (raw bags as ViNT's
``filter_backwards`` cuts them, trajectories into their whole forward runs; ``--keep-backward``
keeps those frames), and an unreadable frame is dropped alone, splitting its episode; the summary
lists the frames dropped per input and why. Options, output folder and topics are checked before
anything is converted. Rerunning an interrupted command (Ctrl-C: exit status 130) resumes it.
Errors are one line (exit status 2); ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
from pathlib import Path

from dataset_conversion.convert import (
    SACSON_METRIC_WAYPOINT_SPACING,
    RunOptions,
    SegmenterOptions,
    format_summary,
    run_conversion,
)
from dataset_conversion.pipeline import DEFAULT_CONTEXT_SIZE, FrameOptions
from dataset_conversion.sources import (
    SACSON_IMAGE_TOPIC,
    SACSON_ODOM_TOPIC,
    VINT_SAMPLE_RATE_HZ,
    LeRobotDatasetSource,
    RosBagSource,
    SourceError,
    VintTrajectorySource,
)
from dataset_conversion.splits import parse_shard
from dataset_conversion.writer import NothingToWriteError
from lerobot_safernav import schema
from lerobot_safernav.cli_errors import add_debug_flag, cli_main
from lerobot_safernav.image_ops import parse_size
from lerobot_safernav.robots import ROBOT_PRESETS, robot_preset
from lerobot_safernav.segmentation.base import DEFAULT_ONEFORMER_ID, SegmentationError, parse_class_ids
from lerobot_safernav.segmentation.segmenters import SEGMENTER_SPEC_HELP

INTERRUPTED_EXIT_CODE = 130  # 128 + SIGINT, what a shell reports for a command stopped by Ctrl-C


def _spacing(text: str) -> float | None:
    if text.strip().lower() == "auto":
        return None
    value = float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"metric waypoint spacing must be > 0, got {value}")
    return value


def _add_common(parser: argparse.ArgumentParser, default_spacing: str, output_required: bool = True) -> None:
    out = parser.add_argument_group("output")
    out.add_argument(
        "--output",
        "-o",
        required=output_required,
        type=Path,
        help="dataset folder to write (must not exist unless --overwrite)",
    )
    out.add_argument(
        "--repo-id",
        default="local/safernav_huron",
        help="repo id recorded in the dataset (default: %(default)s)",
    )
    out.add_argument(
        "--image-size",
        default=f"{schema.DEFAULT_STORED_SIZE[1]}x{schema.DEFAULT_STORED_SIZE[0]}",
        help="WIDTHxHEIGHT (at least 85x64, the smallest policy input) or 'native' (the 4:3-cropped source "
        "size); default %(default)s, which covers vint/safernav's 85x64 and nomad's 96x96 inputs (each "
        "policy's processor resizes)",
    )
    out.add_argument(
        "--metric-waypoint-spacing",
        default=default_spacing,
        type=_spacing,
        help="metres per step recorded in the dataset: a number, or 'auto' = measured mean step of the poses (default %(default)s)",
    )
    out.add_argument(
        "--robot-type", default=None, help="recorded in the dataset (default: --robot, else sacson)"
    )
    out.add_argument(
        "--storage",
        choices=schema.STORAGE_FORMATS,
        default=schema.DEFAULT_STORAGE,
        help="frames as PNG in parquet (image: exact) or lossless H.264 (video: masks exact, RGB within "
        "2/255; faster to load, the more so for larger frames: bench/bench_loader.py compares them); "
        "default %(default)s",
    )
    out.add_argument("--license", default="mit", help="licence id for the dataset card (HuRoN/SACSoN: mit)")
    out.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    seg = parser.add_argument_group("segmentation")
    seg.add_argument("--segmenter", default=f"oneformer:{DEFAULT_ONEFORMER_ID}", help=SEGMENTER_SPEC_HELP)
    seg.add_argument("--segmenter-revision", default=None, help="Hub revision (commit/tag) of the model")
    seg.add_argument(
        "--class-ids", default="3,13,29", help="ADE20K-150 ids counted as traversable (default %(default)s)"
    )
    seg.add_argument(
        "--device", default=None, help="torch device for the model (default: cuda if available, else cpu)"
    )
    seg.add_argument("--batch-size", type=int, default=8, help="frames per segmentation batch")
    data = parser.add_argument_group("episodes and splits")
    data.add_argument(
        "--context-size",
        type=int,
        default=DEFAULT_CONTEXT_SIZE,
        help="episodes shorter than context + 1 + horizon frames are skipped (reported)",
    )
    data.add_argument(
        "--keep-backward",
        action="store_true",
        help="keep backward and stationary stretches; by default every source is cut where a step along the "
        "previous heading is < 1e-5 m (raw bags exactly as ViNT's filter_backwards, other sources into whole "
        "forward runs; dropped frames are reported per input)",
    )
    data.add_argument(
        "--val-fraction",
        type=float,
        default=0.1,
        help="share of source items in the validation split (at least one item when > 0, so with few items "
        "the realized share, printed in the summary, is larger)",
    )
    data.add_argument("--seed", type=int, default=0, help="seed of the train/validation split")
    run = parser.add_argument_group("execution")
    run.add_argument(
        "--num-workers", type=int, default=0, help="parallel worker processes (0 = in this process)"
    )
    run.add_argument("--shard", default="0/1", help="convert only shard i of n ('i/n'); combine with 'merge'")
    run.add_argument(
        "--torch-threads",
        type=int,
        default=None,
        help="torch intra-op threads in this process (workers use 1 each); on a busy CPU, 1 keeps the "
        "process from waiting for threads on cores other processes hold",
    )
    run.add_argument(
        "--staging-dir",
        type=Path,
        default=None,
        help="resumable per-item staging (default: OUTPUT.staging, removed once the dataset is written; "
        "a --staging-dir given here, which shards may share, is kept)",
    )
    run.add_argument("--keep-staging", action="store_true", help="keep OUTPUT.staging after a successful run")
    run.add_argument(
        "--restart", action="store_true", help="discard the staging folder and convert everything again"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="safernav-convert",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("-v", "--verbose", action="store_true")
    add_debug_flag(parser)
    sub = parser.add_subparsers(dest="command", required=True)

    vint = sub.add_parser("vint", help="ViNT-processed trajectory folders (<traj>/<i>.jpg + traj_data.pkl)")
    vint.add_argument("root", type=Path, help="folder of trajectory folders")
    vint.add_argument(
        "--data-splits",
        type=Path,
        default=None,
        help="ViNT data_splits/<name>/ folder with train/ and test/traj_names.txt (overrides --val-fraction)",
    )
    _add_common(vint, default_spacing=str(SACSON_METRIC_WAYPOINT_SPACING))

    bags = sub.add_parser("bags", help="raw ROS 1 bags or ROS 2 bags (sqlite3, MCAP)")
    bags.add_argument(
        "paths",
        nargs="+",
        help="ROS 1 .bag files, ROS 2 bag folders (holding metadata.yaml), or folders searched recursively",
    )
    bags.add_argument(
        "--list-topics",
        action="store_true",
        help="print each bag's topics (type, messages, mean rate over the topic's own messages) and exit; "
        "nothing is converted",
    )
    bags.add_argument(
        "--robot",
        choices=sorted(ROBOT_PRESETS),
        default=None,
        help="a robot preset (lerobot_safernav.robots): its topics and robot type are the defaults",
    )
    bags.add_argument(
        "--image-topic",
        default=None,
        help=f"sensor_msgs/CompressedImage or Image topic (default: the robot's, else {SACSON_IMAGE_TOPIC})",
    )
    bags.add_argument(
        "--odom-topic",
        default=None,
        help=f"nav_msgs/Odometry topic (default: the robot's, else {SACSON_ODOM_TOPIC})",
    )
    bags.add_argument("--sample-rate", type=float, default=VINT_SAMPLE_RATE_HZ, help="Hz (ViNT: 4)")
    bags.add_argument(
        "--ang-offset",
        type=float,
        default=0.0,
        help="added to the odometry yaw (ViNT's ang_offset, sacson: 0)",
    )
    _add_common(bags, default_spacing="auto", output_required=False)  # not needed with --list-topics

    ler = sub.add_parser("lerobot", help="an existing LeRobotDataset (e.g. lerobot/berkeley_gnm_sac_son)")
    ler.add_argument("repo_id")
    ler.add_argument("--root", default=None, help="local copy (default: download from the Hub)")
    ler.add_argument("--image-key", default="observation.images.image")
    ler.add_argument(
        "--position-field", default="observation.state[0:2]", help="KEY[i:j] holding x, y in metres"
    )
    ler.add_argument("--yaw-field", default="observation.state[2]", help="KEY[i] holding the yaw in radians")
    ler.add_argument(
        "--source-fps",
        type=float,
        default=None,
        help="the source's true frame rate (default: its info.json fps)",
    )
    _add_common(ler, default_spacing="auto")

    merge = sub.add_parser("merge", help="combine shards written with --shard i/n")
    merge.add_argument("shards", nargs="+", type=Path)
    merge.add_argument("--output", "-o", required=True, type=Path)
    merge.add_argument("--repo-id", default="local/safernav_huron")
    merge.add_argument("--overwrite", action="store_true")

    tiny = sub.add_parser(
        "tiny-model", help="write a tiny random-init OneFormer (for trying the CLI offline)"
    )
    tiny.add_argument("folder", type=Path)

    sim_bag = sub.add_parser(
        "sim-bag",
        help="write a bag of a simulated robot's drive on its preset topics (for trying bags offline)",
    )
    sim_bag.add_argument("path", type=Path, help="ROS 2 bag folder (or ROS 1 .bag file with --storage ros1)")
    sim_bag.add_argument("--robot", choices=sorted(ROBOT_PRESETS), default="turtlebot4")
    sim_bag.add_argument("--seconds", type=float, default=120.0)
    sim_bag.add_argument("--storage", choices=["mcap", "sqlite3", "ros1"], default="mcap")
    sim_bag.add_argument("--seed", type=int, default=0)
    return parser


def source_from_args(args: argparse.Namespace):
    if args.command == "vint":
        return VintTrajectorySource(
            root=str(args.root), data_splits=str(args.data_splits) if args.data_splits else None
        )
    if args.command == "bags":
        preset = robot_preset(args.robot) if args.robot else None
        return RosBagSource(
            paths=list(args.paths),
            image_topic=args.image_topic or (preset.image_topic if preset else SACSON_IMAGE_TOPIC),
            odom_topic=args.odom_topic or (preset.odom_topic if preset else SACSON_ODOM_TOPIC),
            rate_hz=args.sample_rate,
            ang_offset=args.ang_offset,
        )
    return LeRobotDatasetSource(
        repo_id=args.repo_id,
        root=args.root,
        image_key=args.image_key,
        position_field=args.position_field,
        yaw_field=args.yaw_field,
        source_fps=args.source_fps,
        target_fps=schema.DEFAULT_FPS,
    )


def options_from_args(args: argparse.Namespace) -> RunOptions:
    return RunOptions(
        output=args.output,
        repo_id=args.repo_id,
        staging_dir=args.staging_dir,
        segmenter=SegmenterOptions(
            spec=args.segmenter,
            revision=args.segmenter_revision,
            device=args.device,
            batch_size=args.batch_size,
            class_ids=parse_class_ids(args.class_ids),
        ),
        frames=FrameOptions(
            image_size=parse_size(args.image_size),
            context_size=args.context_size,
            batch_size=args.batch_size,
            keep_backward=args.keep_backward,
        ),
        val_fraction=args.val_fraction,
        seed=args.seed,
        metric_waypoint_spacing=args.metric_waypoint_spacing,
        robot_type=args.robot_type or getattr(args, "robot", None) or "sacson",
        storage=args.storage,
        license=args.license,
        num_workers=args.num_workers,
        shard=parse_shard(args.shard),
        overwrite=args.overwrite,
        keep_staging=args.keep_staging,
    )


@cli_main("safernav-convert", expected=(NothingToWriteError, SegmentationError, SourceError))
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    if args.command == "tiny-model":
        from lerobot_safernav.testing.tiny_models import build_tiny_oneformer

        print(
            f"tiny OneFormer written to {build_tiny_oneformer(args.folder)}; use --segmenter oneformer:{args.folder}"
        )
        return 0
    if args.command == "sim-bag":
        from lerobot_safernav.testing.synthetic import write_simulated_drive

        if args.path.exists():
            raise FileExistsError(f"{args.path} exists; choose a new path")
        path, frames = write_simulated_drive(
            args.path,
            args.robot,
            seconds=args.seconds,
            ros2_storage=None if args.storage == "ros1" else args.storage,
            seed=args.seed,
        )
        print(f"wrote {frames} frames ({frames / 4:.0f} s at 4 Hz) of a simulated {args.robot} to {path}")
        return 0
    if args.command == "bags" and args.list_topics:
        from dataset_conversion.sources.ros_bags import find_bags, format_topics, list_topics

        found = find_bags(list(args.paths))
        if not found:
            raise FileNotFoundError(f"no ROS 1 .bag files or ROS 2 bag folders under {', '.join(args.paths)}")
        for bag in found:
            print(format_topics(bag, list_topics(bag)))
        return 0
    if args.command == "bags" and args.output is None:
        raise SystemExit("the following arguments are required: --output/-o (or --list-topics)")
    if args.command == "merge":
        from dataset_conversion.merge import merge_shards

        manifest = merge_shards(args.shards, args.output, repo_id=args.repo_id, overwrite=args.overwrite)
    else:
        if args.torch_threads:
            import torch

            torch.set_num_threads(args.torch_threads)
        options = options_from_args(args)
        if args.restart and options.resolved_staging_dir().exists():
            shutil.rmtree(options.resolved_staging_dir())
        try:
            manifest = run_conversion(source_from_args(args), options)
        except KeyboardInterrupt:
            staged = options.resolved_staging_dir()
            kept = f"; the items converted so far are kept in {staged}" if staged.exists() else ""
            print(
                f"safernav-convert: interrupted{kept}: run the same command again to resume",
                file=sys.stderr,
            )
            return INTERRUPTED_EXIT_CODE
    print(format_summary(manifest))
    print(f"dataset written to {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
