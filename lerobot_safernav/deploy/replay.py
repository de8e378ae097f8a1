"""Offline replay: run the deployment loop on recorded frames and draw what it decided.

A recorded image folder (``0.jpg, 1.jpg, ...`` as ViNT trajectories are stored) or one episode of
a SAFER-Nav LeRobotDataset goes through the same :class:`~lerobot_safernav.deploy.navigator.Navigator` as a
robot's camera, frame by frame, open loop (the recording does not react to the commands). For each
frame one PNG is written with:

* left: the 4:3-cropped camera frame with the non-traversable part of the mask tinted red;
* right: a top-down view in the robot frame (x forward = up, y left = left) with the main action,
  the segmentation-only action and the blended action of the followed topomap node, the waypoint
  sent to the PD controller, and the step's gamma, (v, w), localization and stop reason.

``path.png`` shows the path: the recorded poses when the episode has them (with each step's
blended waypoints drawn from the pose it was predicted at), otherwise the path obtained by
integrating the commanded (v, w); points are coloured by gamma.

Command line::

    python -m lerobot_safernav.deploy.replay --policy CKPT --frames DIR --topomap DIR --out OUT
    python -m lerobot_safernav.deploy.replay --policy CKPT --dataset ROOT --episode 3 --topomap-every 4 --out OUT
    safernav-replay --policy CKPT --bag BAG [--robot turtlebot4] --topomap TOPOMAP --out OUT
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

import lerobot_safernav
from lerobot_safernav.checkpoints.sources import check_policy_source
from lerobot_safernav.cli_errors import add_debug_flag, cli_main
from lerobot_safernav.deploy import navigation
from lerobot_safernav.deploy.options import ENCODER_BACKENDS
from lerobot_safernav.deploy.realtime import OVERRUN_MODES, replay_at_camera_rate
from lerobot_safernav.deploy.recordings import (  # noqa: F401 (the readers' old home)
    RecordedEpisode,
    read_bag_recording,
    read_dataset_episode,
    read_image_folder,
    topomap_from_dataset_episode,
)
from lerobot_safernav.deploy.topomap import add_bag_arguments, read_bag_from_args
from lerobot_safernav.segmentation.segmenters import check_segmenter_spec, make_segmenter

if TYPE_CHECKING:  # the navigator and its commands import torch: imported where a replay runs
    from lerobot_safernav.deploy.commands import Command, NavigatorConfig
    from lerobot_safernav.deploy.navigator import Navigator

FRAME_FILE = "frame_{:05d}.png"
PATH_FILE = "path.png"
VIDEO_FILE = "replay.mp4"
SUMMARY_FILE = "replay.json"
TIMING_FILE = "timing.json"


@dataclass
class ReplayResult:
    commands: list[Command]
    frame_files: list[Path] = field(default_factory=list)
    path_file: Path | None = None
    video_file: Path | None = None
    summary_file: Path | None = None


def replay(
    policy,
    recording: RecordedEpisode | Sequence[np.ndarray],
    topomap: navigation.Topomap,
    out_dir: str | Path,
    *,
    segmenter=None,
    config: NavigatorConfig | None = None,
    use_recorded_masks: bool = True,
    video: bool = False,
    draw: bool = True,
) -> ReplayResult:
    """Run a Navigator over ``recording`` (a :class:`RecordedEpisode` or a list of frames at the
    policy's fps) and write ``frame_XXXXX.png`` per frame, ``path.png``, ``replay.json`` and,
    with ``video``, ``replay.mp4`` into ``out_dir``.

    Masks: the recording's masks when it has them and ``use_recorded_masks``; else ``segmenter``.
    Timestamps: the recording's, else frame i at i / fps.
    """
    from lerobot_safernav.deploy.navigator import Navigator
    from lerobot_safernav.deploy.replay_drawing import FrameRenderer, draw_path, write_video

    episode = recording if isinstance(recording, RecordedEpisode) else RecordedEpisode(list(recording))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    navigator = Navigator(policy, topomap, segmenter, config=config)
    fps = float(policy.config.fps)
    times = episode.timestamps if episode.timestamps is not None else np.arange(len(episode.frames)) / fps
    masks = episode.masks if (use_recorded_masks and episode.masks is not None) else None
    renderer = FrameRenderer(navigator.spacing, len(topomap)) if draw else None
    result = ReplayResult(commands=[])
    images = []
    try:
        for i, frame in enumerate(episode.frames):
            given = None if masks is None else masks[i]
            cmd = navigator.step(frame, float(times[i]), mask=given)
            result.commands.append(cmd)
            if renderer is None:
                continue
            cropped = navigator.preprocess.crop(frame)
            image = renderer.render(cropped, displayed_mask(navigator, given, cropped.shape[:2]), cmd, i)
            path = out_dir / FRAME_FILE.format(i)
            from PIL import Image

            Image.fromarray(image).save(path)
            result.frame_files.append(path)
            if video:
                images.append(image)
    finally:
        if renderer is not None:
            renderer.close()
    if draw:
        result.path_file = draw_path(
            out_dir / PATH_FILE, result.commands, episode.poses, f"replay of {Path(episode.source).name}"
        )
    if video and images:
        result.video_file = write_video(out_dir / VIDEO_FILE, images, fps)
    result.summary_file = out_dir / SUMMARY_FILE
    result.summary_file.write_text(json.dumps(summarize(result.commands), indent=1))
    return result


def replay_timed(
    policy,
    episode: RecordedEpisode,
    topomap: navigation.Topomap,
    out_dir: str | Path,
    *,
    camera_fps: float | None = None,
    segmenter=None,
    config: NavigatorConfig | None = None,
    use_recorded_masks: bool = True,
) -> dict:
    """Replay ``episode`` against the wall clock at ``camera_fps`` (default: the recording's rate)
    with :func:`~lerobot_safernav.deploy.realtime.replay_at_camera_rate`, nothing drawn, and write
    ``timing.json``: each step's frame, compute time and command, the dropped frames (counted by the
    replay and by the navigator) and the late steps. Returns the summary."""
    from lerobot_safernav.deploy.commands import NavigatorConfig
    from lerobot_safernav.deploy.navigator import Navigator

    if camera_fps is None:
        times = episode.timestamps
        camera_fps = 1.0 / float(np.median(np.diff(times))) if times is not None and len(times) > 1 else None
        camera_fps = camera_fps or float(policy.config.fps)
    config = replace(config or NavigatorConfig(), camera_fps=camera_fps)
    navigator = Navigator(policy, topomap, segmenter, config=config)
    masks = episode.masks if (use_recorded_masks and episode.masks is not None) else None
    record = replay_at_camera_rate(navigator, episode.frames, camera_fps, masks)
    last = record.commands[-1]
    summary = {
        **record.summary(),
        "navigator_dropped_frames": last.dropped_frames,
        "late_steps": last.late_steps,
        "max_step_ms": 1000 * (config.max_step_s or navigator.decision_period),
        "overrun": config.overrun,
        "reached_goal": bool(last.reached_goal),
    }
    steps = [
        {
            "frame": i,
            "compute_ms": 1000 * seconds,
            "decision": c.stepped,
            "stopped_reason": c.stopped_reason,
        }
        for i, c, seconds in zip(record.stepped_frames, record.commands, record.compute_s)
    ]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / TIMING_FILE).write_text(json.dumps({"summary": summary, "steps": steps}, indent=1))
    return summary


def displayed_mask(navigator: Navigator, given: np.ndarray | None, cropped_shape) -> np.ndarray | None:
    """The mask to draw over the cropped frame: the caller's, cropped like the frame (full
    resolution), else the one the policy's current context frame used (at the policy's resolution)."""
    if given is not None:
        given = np.asarray(given)
        if given.ndim == 3:
            given = given[..., 0]
        from lerobot_safernav.image_ops import center_crop_to_aspect

        return given if given.shape == tuple(cropped_shape) else center_crop_to_aspect(given)
    if navigator.with_masks and len(navigator.history):
        return navigator.history.latest.mask[0].cpu().numpy() > 0.5
    return None


def summarize(commands: Sequence[Command]) -> list[dict]:
    """One JSON-friendly record per frame (the numbers the PNGs show)."""

    def listed(a):
        return None if a is None else np.round(np.asarray(a, dtype=np.float64), 5).tolist()

    return [
        {
            "t": c.timestamp,
            "stepped": c.stepped,
            "v": c.v,
            "w": c.w,
            "gamma": c.gamma,
            "closest_node": c.closest_node,
            "reached_goal": c.reached_goal,
            "stopped_reason": c.stopped_reason,
            "waypoint": listed(c.waypoint),
            "distances": listed(c.distances),
            "candidate_start": c.candidate_start,
            "mask_age": c.mask_age,
        }
        for c in commands
    ]


def load_policy(path: str):
    """A navigation policy's checkpoint folder or Hub id (``check_checkpoint.load_policy``)."""
    from lerobot_safernav.checkpoints.check_checkpoint import load_policy as load_checkpoint

    return load_checkpoint(path)[0]


@cli_main("safernav-replay")
def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description="Replay recorded frames through the SAFER-Nav deployment loop."
    )
    parser.add_argument(
        "--policy", required=True, help="safernav, vint, gnm or nomad checkpoint folder / Hub id"
    )
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--frames", help="folder of 0.jpg, 1.jpg, ... (ViNT trajectory layout)")
    src.add_argument("--dataset", help="root of a SAFER-Nav LeRobotDataset")
    src.add_argument(
        "--bag", help="a ROS 1 .bag file or ROS 2 bag folder, sampled at 4 Hz as the conversion does"
    )
    parser.add_argument("--episode", type=int, default=0)
    add_bag_arguments(parser)
    parser.add_argument(
        "--topomap", help="topomap folder (0.png, 1.png, ...); default: built from the recording"
    )
    parser.add_argument(
        "--topomap-every", type=int, default=4, help="node every k frames when built from the recording"
    )
    parser.add_argument(
        "--segmenter",
        default=None,
        help="segmenter spec (lerobot_safernav.segmentation.segmenters.make_segmenter); default: the dataset's masks",
    )
    parser.add_argument("--ignore-recorded-masks", action="store_true")
    parser.add_argument("--out", required=True)
    parser.add_argument("--video", action="store_true")
    parser.add_argument("--goal-node", type=int, default=-1)
    own = "default: the policy's saved config (navigate.py's %s)"
    parser.add_argument("--radius", type=int, default=None, help=own % navigation.DEFAULT_RADIUS)
    parser.add_argument(
        "--close-threshold", type=float, default=None, help=own % navigation.DEFAULT_CLOSE_THRESHOLD
    )
    parser.add_argument("--waypoint", type=int, default=None, help=own % navigation.DEFAULT_WAYPOINT_INDEX)
    timing = parser.add_argument_group("real time (--realtime: nothing drawn, timing.json written)")
    timing.add_argument(
        "--realtime",
        action="store_true",
        help="play the frames against the wall clock at the camera's rate, always stepping on the newest "
        "frame, and measure each step's compute time and the frames dropped",
    )
    timing.add_argument("--camera-fps", type=float, default=None, help="default: the recording's rate")
    timing.add_argument(
        "--overrun",
        choices=OVERRUN_MODES,
        default="drop",
        help="a step over --max-step-ms: drop (count it, go on with the newest frame) or stop the robot",
    )
    timing.add_argument(
        "--max-step-ms",
        type=float,
        default=None,
        help="compute budget of a step (default: one decision period)",
    )
    timing.add_argument(
        "--encoder-dtype", choices=["float32", "bfloat16"], default="float32", help="the policy's encoders"
    )
    timing.add_argument(
        "--encoder-backend",
        choices=ENCODER_BACKENDS,
        default="channels_last",
        help="what runs the policy's network calls (onnxruntime: faster on a CPU, see deploy/onnx_encoders.py)",
    )
    add_debug_flag(parser)
    args = parser.parse_args(argv)
    # the inputs that need no model are checked and read first, so that a bad one is refused before
    # torch loads
    check_policy_source(args.policy, "--policy")
    if args.segmenter:
        check_segmenter_spec(args.segmenter)
    if args.bag:
        episode = read_bag_from_args(args)
    elif args.frames:
        episode = read_image_folder(args.frames)
    else:
        episode = read_dataset_episode(args.dataset, args.episode)
    topomap = (
        navigation.Topomap.from_folder(args.topomap)
        if args.topomap
        else navigation.Topomap.from_frames(episode.frames, args.topomap_every)
    )
    lerobot_safernav.register()
    from lerobot_safernav.deploy.commands import NavigatorConfig

    policy = load_policy(args.policy)
    segmenter = make_segmenter(args.segmenter) if args.segmenter else None
    config = NavigatorConfig(
        goal_node=args.goal_node,
        radius=args.radius,
        close_threshold=args.close_threshold,
        waypoint_index=args.waypoint,
        overrun=args.overrun,
        max_step_s=None if args.max_step_ms is None else args.max_step_ms / 1000.0,
        encoder_dtype=args.encoder_dtype,
        encoder_backend=args.encoder_backend,
    )
    if args.realtime:
        summary = replay_timed(
            policy,
            episode,
            topomap,
            args.out,
            camera_fps=args.camera_fps,
            segmenter=segmenter,
            config=config,
            use_recorded_masks=not args.ignore_recorded_masks,
        )
        print(
            f"{summary['frames_offered']} frames at {summary['camera_fps']:.1f} Hz: {summary['frames_stepped']} "
            f"stepped, {summary['frames_dropped']} dropped, {summary['decisions']} decisions, step ms median "
            f"{summary['step_ms_median']:.1f} / p95 {summary['step_ms_p95']:.1f} / max {summary['step_ms_max']:.1f}, "
            f"{summary['late_steps']} over the {summary['max_step_ms']:.0f} ms budget"
            + (f", stopped: {', '.join(summary['stopped_reasons'])}" if summary["stopped_reasons"] else "")
            + f" -> {Path(args.out) / TIMING_FILE}"
        )
        return
    result = replay(
        policy,
        episode,
        topomap,
        args.out,
        segmenter=segmenter,
        config=config,
        use_recorded_masks=not args.ignore_recorded_masks,
        video=args.video,
    )
    stops = sum(c.stopped for c in result.commands)
    print(
        f"{len(result.frame_files)} frames -> {args.out} ({stops} stop commands, final node {result.commands[-1].closest_node}"
        f"/{len(topomap) - 1}, reached goal: {result.commands[-1].reached_goal})"
    )


if __name__ == "__main__":
    main()
