"""``safernav-sim demo``: a policy driving in the simulator, in minutes on a CPU.

The study's stages (``study.Study``) at the demo's sizes (:data:`DEMO_SCALE`), starting from the
committed GNM backbone (:data:`DEFAULT_BACKBONE`):

1. ``data_boxes``: a small dataset of expert runs in randomized corridors with training boxes;
2. ``drive``: the backbone in closed loop in the obstacle-free TE and CY with privileged
   localization (the trials of the study's gate G1), a trajectory picture per trial;
3. ``safernav``: a short SAFER-Nav fine-tune on the frozen backbone (the study's recipe,
   ``StudyScale.safernav_settings``, for :data:`DEMO_SCALE`'s few steps);
4. ``random``: the fine-tune beside the backbone on held-out randomized corridors with
   out-of-distribution boxes, a trajectory picture per corridor;
5. ``video``: an MP4 of one run (camera view beside the top-down map), re-rendered from the run's
   recorded poses;
6. ``report``: ``report.md`` (``demo_report.write_demo_report``) with the pictures embedded.

Every closed-loop stage steers to predicted waypoint 1 (``StudyScale.waypoint_index``), where the
committed backbone drives. Datasets and checkpoints go to ``--work``, the report and pictures to
``--out``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from lerobot_safernav.sim.evaluation.study import Study
from lerobot_safernav.sim.evaluation.study_scales import SCALES

# The GNM (conv4) the full study's recipe trained, committed with the repository (12 MB).
DEFAULT_BACKBONE = (
    Path(__file__).resolve().parents[3]
    / "results"
    / "sim_study"
    / "backbone_episode_ends"
    / "pretrained_model_003500"
)

# The full study's recipe (backbone, encoder, frame stride, SAFER-Nav's settings and rate, waypoint 1,
# privileged localization among boxes) at sizes a newcomer's CPU runs in minutes: the fine-tune is a
# demonstration of the path, not the study's 1,200-step result.
DEMO_SCALE = replace(
    SCALES["full"],
    name="drive_demo",
    box_runs=24,
    corridor_length=(8.0, 14.0),
    safernav_steps=200,
    safernav_seeds=(1000,),  # one fine-tune: the full scale's three seeds are its result's, not a demo's
    privileged_benchmark=False,
    nomad_steps=0,
    checkpoints=1,
    robots=("robomaster",),
    dynamic=(),
    gate_trials=2,
    random_trials=4,
    random_length=(6.0, 10.0),
)

DEMO_STAGES = ("data_boxes", "backbone", "drive", "safernav", "random", "video", "report")
VIDEO_FILE = "video/{method}_{env}_trial{trial}.mp4"
VIDEO_FPS = 6  # frames per second of the MP4; one frame per 2 decisions (4 Hz): 3x real time
VIDEO_EVERY = 2
CAMERA_SIZE = (144, 192)  # (H, W) the camera view is rendered at for the MP4 (the policy sees 64x85)
MAP_HEIGHT_IN = 4.5  # inches at 96 dpi: 432 pixels, the camera view x 3


class Demo(Study):
    """The study's stages at the demo's scale, with trajectory pictures of the box corridors, a video
    stage and the demo's own report."""

    def stage_drive(self) -> dict:
        """The backbone in the obstacle-free TE and CY, privileged localization (G1's trials)."""
        from lerobot_safernav.sim.evaluation.benchmark import run_benchmark
        from lerobot_safernav.sim.evaluation.study import goal_rate_summary

        baseline = self.scale.backbone
        settings = self.benchmark_settings(localization="privileged", **self.gate_episodes())
        report = run_benchmark(
            {baseline: str(self.checkpoint("backbone"))}, [baseline], settings, self.out / "drive"
        )
        return goal_rate_summary(report)

    def stage_random(self) -> dict:
        methods = list(self.scale.methods_random)
        return self._benchmark("random", methods, self.random_settings(plots=True))

    def stage_video(self) -> dict:
        """An MP4 of the backbone's first TE trial with privileged localization."""
        results = json.loads((self.out / "drive" / "results.json").read_text())
        episode = next(e for e in results["episodes"] if e["env"] == "TE" and e["trial"] == 0)
        path = self.out / VIDEO_FILE.format(method=episode["method"], env="te", trial=0)
        frames = save_episode_video(path, episode, results["settings"])
        return {"video": str(path), "frames": frames, "fps": VIDEO_FPS}

    def stage_report(self) -> dict:
        from lerobot_safernav.sim.evaluation.demo_report import report_from_outputs

        path = report_from_outputs(self, [s for s in DEMO_STAGES if s != "report"], demo_command(self))
        return {"report": str(path)}


def demo_command(demo) -> str:
    """The ``safernav-sim demo`` command line that gives ``demo``'s scale and folders."""
    parts = ["safernav-sim", "demo", "--out", str(demo.out), "--work", str(demo.work)]
    if Path(demo.backbone_checkpoint).resolve() != DEFAULT_BACKBONE.resolve():
        parts += ["--backbone", str(demo.backbone_checkpoint)]
    if demo.scale.safernav_steps != DEMO_SCALE.safernav_steps:
        parts += ["--steps", str(demo.scale.safernav_steps)]
    if demo.scale.random_trials != DEMO_SCALE.random_trials:
        parts += ["--corridors", str(demo.scale.random_trials)]
    if demo.threads != 2:
        parts += ["--threads", str(demo.threads)]
    return " ".join(parts)


def save_episode_video(path: Path, episode: dict, settings: dict) -> int:
    """Write an MP4 of one benchmark episode (an entry of a ``results.json``'s ``episodes``, run under
    that file's ``settings``): the camera view at :data:`CAMERA_SIZE` beside the top-down map with the
    path so far. The trial's world is rebuilt from its seeds and the frames rendered at the recorded
    poses (static scenes only). Returns the number of frames."""
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.video_utils import encode_video_frames
    from PIL import Image

    from lerobot_safernav.sim.env import CorridorTask
    from lerobot_safernav.sim.evaluation.benchmark import (
        BenchmarkSettings,
        _task_settings,
        static_scenario,
        trial_seeds,
    )
    from lerobot_safernav.sim.world.render import Renderer

    bench = BenchmarkSettings(**settings)
    env = episode["env"]
    if env.lower() not in ("te", "cy", "random"):
        raise ValueError(f"episode env {env!r}: only static scenes (TE, CY, RANDOM) can be re-rendered")
    obstacle_seed, start_seed, _ = trial_seeds(bench.seed, env, bench.trials)[episode["trial"]]
    task = CorridorTask(static_scenario(env.lower(), bench), episode["robot"], _task_settings(bench, 64, 85))
    task.reset(obstacle_seed, np.random.default_rng(start_seed))
    poses = np.asarray(episode["trajectory"], dtype=float)
    if not np.allclose(poses[0], task.robot.pose, atol=1e-3):
        raise ValueError(
            f"episode {episode['method']} {env} trial {episode['trial']}: its first pose {poses[0].tolist()} is "
            f"not the trial's start {task.robot.pose.tolist()} (other settings than its results.json's?)"
        )
    renderer = Renderer(task.robot_spec.camera, *CAMERA_SIZE)
    drawer = _MapDrawer(task, poses, np.asarray(episode["collision_points"]).reshape(-1, 2), episode)
    path.parent.mkdir(parents=True, exist_ok=True)
    indices = list(range(0, len(poses), VIDEO_EVERY))
    if indices[-1] != len(poses) - 1:
        indices.append(len(poses) - 1)
    with tempfile.TemporaryDirectory() as frames_dir:
        try:
            for n, i in enumerate(indices):
                camera = renderer.render(task.layout.world, poses[i]).rgb
                Image.fromarray(_side_by_side(camera, drawer.draw(i))).save(
                    Path(frames_dir) / f"frame-{n:06d}.png"
                )
        finally:
            drawer.close()
        encode_video_frames(
            frames_dir, path, VIDEO_FPS, RGBEncoderConfig(vcodec="h264", g=None, crf=23), overwrite=True
        )
    return len(indices)


def _side_by_side(camera: np.ndarray, panel: np.ndarray) -> np.ndarray:
    """The camera view scaled to the map panel's height (pixel repetition) beside it, even sides."""
    scale = max(panel.shape[0] // camera.shape[0], 1)
    camera = camera.repeat(scale, axis=0).repeat(scale, axis=1)
    height = max(camera.shape[0], panel.shape[0])
    pad = lambda image: np.pad(  # noqa: E731
        image, ((0, height - image.shape[0]), (0, 0), (0, 0)), constant_values=255
    )
    row = np.concatenate([pad(camera), np.full((height, 4, 3), 255, np.uint8), pad(panel)], axis=1)
    return np.pad(row, ((0, row.shape[0] % 2), (0, row.shape[1] % 2), (0, 0)), constant_values=255)


class _MapDrawer:
    """The trial's top-down map (drawn once) with the path up to a pose and the robot's heading."""

    def __init__(self, task, poses: np.ndarray, collisions: np.ndarray, episode: dict):
        from lerobot_safernav.sim.evaluation.benchmark_report import _pyplot, draw_map
        from lerobot_safernav.sim.evaluation.methods import METHODS

        plt = _pyplot()
        nodes = task.recorded.node_poses
        points = np.concatenate([poses[:, :2], nodes[:, :2]])
        x0, y0 = points.min(axis=0) - 1.5
        x1, y1 = points.max(axis=0) + 1.5
        aspect = (y1 - y0) / max(x1 - x0, 1e-6)
        width = min(max(MAP_HEIGHT_IN / aspect, 2.5), 7.0)
        self.fig, self.ax = plt.subplots(figsize=(width, MAP_HEIGHT_IN), dpi=96)
        draw_map(self.ax, task.layout, nodes)
        self.ax.set_xlim(x0, x1)
        self.ax.set_ylim(y0, y1)
        self.ax.set_xticks([])
        self.ax.set_yticks([])
        color = METHODS[episode["method"]].color
        (self.path,) = self.ax.plot([], [], "-", color=color, lw=2.0, zorder=5)
        (self.robot,) = self.ax.plot([], [], "o", color=color, mec="k", ms=7, zorder=8)
        (self.heading,) = self.ax.plot([], [], "-", color="k", lw=1.5, zorder=8)
        (self.hits,) = self.ax.plot([], [], "x", color="red", ms=9, mew=2.5, zorder=9)
        self.poses, self.collisions = poses, collisions
        # a collision is shown from the pose nearest to its onset point on
        self.onsets = [int(np.argmin(np.linalg.norm(poses[:, :2] - c, axis=1))) for c in collisions]
        self.label = f"{METHODS[episode['method']].label}, {episode['env']} trial {episode['trial']}"
        self.outcome = "goal reached" if episode["success"] else episode["end_reason"]
        self.ax.set_title(f"{self.label}\n{self.outcome}", fontsize=8)  # the room of draw()'s two lines
        self.fig.tight_layout()

    def draw(self, i: int) -> np.ndarray:
        from lerobot_safernav.sim.env import DT

        x, y, yaw = self.poses[i]
        self.path.set_data(self.poses[: i + 1, 0], self.poses[: i + 1, 1])
        self.robot.set_data([x], [y])
        self.heading.set_data([x, x + 0.6 * np.cos(yaw)], [y, y + 0.6 * np.sin(yaw)])
        shown = [c for c, onset in zip(self.collisions, self.onsets) if onset <= i]
        self.hits.set_data([c[0] for c in shown], [c[1] for c in shown])
        end = f": {self.outcome}" if i == len(self.poses) - 1 else ""
        self.ax.set_title(f"{self.label}\nt = {i * DT:.1f} s, collisions: {len(shown)}{end}", fontsize=8)
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        import matplotlib.pyplot as plt

        plt.close(self.fig)


def run_demo(
    out: str | Path,
    work: str | Path,
    *,
    backbone: str | Path = DEFAULT_BACKBONE,
    steps: int | None = None,
    corridors: int | None = None,
    threads: int = 2,
    seed: int = 0,
) -> Demo:
    """Run the demo from scratch into ``out`` (report, pictures, MP4) and ``work`` (data, checkpoint),
    both emptied first; ``steps`` / ``corridors`` override the fine-tune's steps and the number of box
    corridors of the comparison."""
    overrides = {}
    if steps is not None:
        overrides["safernav_steps"] = int(steps)
    if corridors is not None:
        overrides["random_trials"] = int(corridors)
    out, work = Path(out), Path(work)
    for directory in (out, work):
        if directory.exists():
            shutil.rmtree(directory)
    demo = Demo(
        replace(DEMO_SCALE, **overrides),
        out,
        work,
        threads=threads,
        seed=seed,
        backbone_checkpoint=Path(backbone),
    )
    started = time.perf_counter()
    demo.run(list(DEMO_STAGES))
    demo.say(f"demo finished in {(time.perf_counter() - started) / 60:.1f} min")
    return demo
