"""``safernav-topomap``: a topological map folder from a recorded traversal.

    safernav-topomap OUT --bag BAG [--robot turtlebot4 | --image-topic T --odom-topic T] [--every-s 1]
    safernav-topomap OUT --images DIR [--fps 4] [--every-s 1]
    safernav-topomap OUT --dataset ROOT [--episode 3] [--every-m 1.0]

A node is kept every ``--every-s`` seconds of the recording (default 1 s, as ViNT's
``create_topomap.py`` keeps one per second) or every ``--every-m`` metres of odometry, plus the last
frame on the route, so the map ends where the traversal got. With odometry, a stretch driven in
reverse and the drive back over it are left out of the node choice and of the path length
(:func:`route_frames`): the map runs forward along the route only. Bags are sampled at the policy's
4 Hz as ``safernav-convert bags`` samples them; an unreadable frame is left out with a warning, as
the conversion drops it. ``OUT`` gets ``0.png, 1.png, ...`` (ViNT's topomap layout, read by
:class:`~lerobot_safernav.deploy.navigation.Topomap`, the Navigator, ``safernav-replay --topomap`` and the
ROS 2 node), ``topomap.json`` (source, rule, the frames left out, each node's frame, time, pose and
path length) and ``contact_sheet.png``, the nodes side by side for a person to check before driving
on the map.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from dataset_conversion.pipeline import _true_runs
from lerobot_safernav import schema
from lerobot_safernav.cli_errors import add_debug_flag, cli_main
from lerobot_safernav.deploy import navigation
from lerobot_safernav.deploy.recordings import (
    RecordedEpisode,
    read_bag_recording,
    read_dataset_episode,
    read_image_folder,
)

METADATA_FILE = "topomap.json"
CONTACT_SHEET_FILE = "contact_sheet.png"
DEFAULT_EVERY_S = 1.0
ROUTE_TOLERANCE_M = 1e-6


def recording_times(recording: RecordedEpisode, fps: float) -> np.ndarray:
    """The frames' times in seconds: recorded ones, else frame index / ``fps``."""
    if recording.timestamps is not None:
        return np.asarray(recording.timestamps, dtype=np.float64)
    return np.arange(len(recording.frames)) / float(fps)


def route_frames(poses: np.ndarray) -> np.ndarray:
    """Per frame, whether it lies on the route forward: at or beyond the farthest point reached so far
    along the driven path. A step counts backwards when its displacement along the previous heading is
    negative (as the conversion's forward cut measures it), so frames recorded while reversing, and
    those driving back over the reversed stretch (places the map already has), are False."""
    positions, yaws = np.asarray(poses, dtype=np.float64)[:, :2], np.asarray(poses, dtype=np.float64)[:, 2]
    delta = np.diff(positions, axis=0)
    along = delta[:, 0] * np.cos(yaws[:-1]) + delta[:, 1] * np.sin(yaws[:-1])
    progress = np.concatenate(
        [[0.0], np.cumsum(np.where(along < 0, -1.0, 1.0) * np.linalg.norm(delta, axis=1))]
    )
    farthest_before = np.concatenate([[-np.inf], np.maximum.accumulate(progress)[:-1]])
    # back at the farthest point is on the route again, whatever the rounding of the sums on the way
    return progress >= farthest_before - ROUTE_TOLERANCE_M


def save_contact_sheet(path: Path, images: list[np.ndarray], labels: list[str], title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    small = len(images) <= 24  # a long map gets smaller thumbnails, 12 a row, so the sheet stays readable
    cols = min(6 if small else 12, len(images))
    thumb = 2.2 if small else 1.2
    rows = math.ceil(len(images) / cols)
    aspect = images[0].shape[0] / images[0].shape[1]
    fig, axes = plt.subplots(
        rows, cols, figsize=(thumb * cols, (thumb * aspect + 0.35) * rows + 0.5), squeeze=False
    )
    for ax in axes.flat:
        ax.axis("off")
    for ax, img, label in zip(axes.flat, images, labels):
        ax.imshow(img)
        ax.set_title(label, fontsize=8 if small else 6)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_topomap(
    out: str | Path,
    recording: RecordedEpisode,
    *,
    every_s: float | None = None,
    every_m: float | None = None,
    fps: float = schema.DEFAULT_FPS,
    overwrite: bool = False,
) -> list[int]:
    """Write the topomap of ``recording`` to ``out`` (see the module docstring); returns the node frames.

    Nodes are chosen among the frames on the route forward (:func:`route_frames`; all frames when the
    recording has no poses), and ``path_m`` is the path along those frames. An existing topomap in
    ``out`` is kept unless ``overwrite`` (then its node images are removed first, so no node of the
    old map survives in the new one)."""
    out = Path(out)
    if every_s is None and every_m is None:
        every_s = DEFAULT_EVERY_S
    times = recording_times(recording, fps)
    positions = recording.poses[:, :2] if recording.poses is not None else None
    if every_m is not None and positions is None:
        raise ValueError(f"{recording.source}: --every-m needs odometry poses, which this recording lacks")
    on_route = route_frames(recording.poses) if positions is not None else np.ones(len(times), dtype=bool)
    route = np.flatnonzero(on_route)
    route_positions = positions[route] if positions is not None else None
    picked = navigation.topomap_node_indices(times[route], route_positions, every_s=every_s, every_m=every_m)
    nodes = [int(route[i]) for i in picked]
    old = navigation.integer_named_images(out) if out.is_dir() and _has_nodes(out) else []
    if old and not overwrite:
        raise FileExistsError(
            f"'{out}' already holds a topomap ({len(old)} nodes); pass --overwrite to replace it"
        )
    for path in old:
        path.unlink()
    images = [recording.frames[i] for i in nodes]
    navigation.Topomap(images).save(out)
    travelled = (
        np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route_positions, axis=0), axis=1))])
        if route_positions is not None
        else None
    )
    entries = []
    for node, (frame, along_route) in enumerate(zip(nodes, picked)):
        entry = {"node": node, "frame": frame, "time_s": round(float(times[frame] - times[0]), 6)}
        if recording.poses is not None:
            entry["pose"] = [round(float(v), 6) for v in recording.poses[frame]]
            entry["path_m"] = round(float(travelled[along_route]), 6)
        entries.append(entry)
    rule = {"every_s": every_s} if every_s is not None else {"every_m": every_m}
    metadata = {
        "source": recording.source,
        "frames": len(recording.frames),
        "rule": rule,
        "off_route_frames": [[start, stop - 1] for start, stop in _true_runs(~on_route)],
        "unreadable_frames_skipped": list(recording.skipped),
        "nodes": entries,
    }
    (out / METADATA_FILE).write_text(json.dumps(metadata, indent=2))
    labels = [
        f"node {e['node']}: {e['time_s']:.1f} s" + (f", {e['path_m']:.1f} m" if "path_m" in e else "")
        for e in entries
    ]
    rule_text = f"every {every_s:g} s" if every_s is not None else f"every {every_m:g} m"
    save_contact_sheet(
        out / CONTACT_SHEET_FILE, images, labels, f"{len(nodes)} nodes, {rule_text}: {recording.source}"
    )
    return nodes


def _has_nodes(folder: Path) -> bool:
    try:
        return bool(navigation.integer_named_images(folder))
    except FileNotFoundError:
        return False


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="safernav-topomap", description="Build a topomap folder from a recorded traversal."
    )
    parser.add_argument(
        "out", help="topomap folder to write (0.png, 1.png, ..., topomap.json, contact_sheet.png)"
    )
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--bag", help="a ROS 1 .bag file or a ROS 2 bag folder (sqlite3 or MCAP)")
    src.add_argument("--images", help="a folder of 0.jpg, 1.jpg, ... (ViNT's trajectory layout)")
    src.add_argument("--dataset", help="root of a SAFER-Nav LeRobotDataset")
    parser.add_argument("--episode", type=int, default=0, help="dataset episode (default %(default)s)")
    add_bag_arguments(parser)
    parser.add_argument(
        "--fps",
        type=float,
        default=schema.DEFAULT_FPS,
        help="frame rate of an image folder (default %(default)s)",
    )
    spacing = parser.add_mutually_exclusive_group()
    spacing.add_argument("--every-s", type=float, default=None, help="a node every S seconds (default 1)")
    spacing.add_argument("--every-m", type=float, default=None, help="a node every D metres of odometry")
    parser.add_argument("--overwrite", action="store_true", help="replace a topomap already in OUT")
    add_debug_flag(parser)
    return parser


def add_bag_arguments(parser: argparse.ArgumentParser) -> None:
    """``--robot``, ``--image-topic``, ``--odom-topic``: how a command reading a bag finds its topics."""
    from lerobot_safernav.robots import ROBOT_PRESETS

    parser.add_argument("--robot", choices=sorted(ROBOT_PRESETS), help="topic defaults of a robot preset")
    parser.add_argument(
        "--image-topic", default=None, help="bag image topic (default: the robot's, or HuRoN's)"
    )
    parser.add_argument(
        "--odom-topic", default=None, help="bag odometry topic (default: the robot's, or HuRoN's)"
    )


def read_bag_from_args(args: argparse.Namespace, *, skip_unreadable: bool = False) -> RecordedEpisode:
    """The bag named by ``--bag``, its topics from ``--image-topic`` / ``--odom-topic`` / ``--robot``;
    ``skip_unreadable``: see :func:`read_bag_recording`."""
    from dataset_conversion.sources import SACSON_IMAGE_TOPIC, SACSON_ODOM_TOPIC, SourceError
    from lerobot_safernav.robots import robot_preset

    preset = robot_preset(args.robot) if args.robot else None
    image_topic = args.image_topic or (preset.image_topic if preset else SACSON_IMAGE_TOPIC)
    odom_topic = args.odom_topic or (preset.odom_topic if preset else SACSON_ODOM_TOPIC)
    try:
        return read_bag_recording(args.bag, image_topic, odom_topic, skip_unreadable=skip_unreadable)
    except SourceError as err:  # a bag that cannot be read: one line, naming the file
        raise ValueError(str(err)) from err


def read_recording(args: argparse.Namespace) -> RecordedEpisode:
    if args.bag:
        return read_bag_from_args(args, skip_unreadable=True)
    if args.images:
        return read_image_folder(args.images)
    return read_dataset_episode(args.dataset, args.episode)


@cli_main("safernav-topomap")
def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    recording = read_recording(args)
    for skipped in recording.skipped:
        print(f"safernav-topomap: warning: {skipped}; frame skipped", file=sys.stderr)
    nodes = write_topomap(
        args.out,
        recording,
        every_s=args.every_s,
        every_m=args.every_m,
        fps=args.fps,
        overwrite=args.overwrite,
    )
    off_route = 0 if recording.poses is None else int((~route_frames(recording.poses)).sum())
    left_out = f", {off_route} off the route forward left out" if off_route else ""
    print(
        f"{len(nodes)} nodes from {len(recording.frames)} frames{left_out} -> {args.out} "
        f"(check {Path(args.out) / CONTACT_SHEET_FILE})"
    )
    return 0


if __name__ == "__main__":
    main()
