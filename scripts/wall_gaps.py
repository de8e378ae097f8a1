"""How close a method's runs come to the walls, against the expert's own traversal of the same corridor.

    .venv/bin/python scripts/wall_gaps.py <benchmark dir> [--plot ENV:x0,x1,y0,y1 --plot-out file.png]

``<benchmark dir>`` holds a ``results.json`` of ``safernav-sim benchmark`` with per-step trajectories
(the benchmark keeps them; the committed, trimmed copies do not). For every robot x env it prints

* the expert's smallest footprint-to-wall gap along the topomap traversal the trials localize on, and
  where;
* each run's smallest gap, where and at which step, and its end reason;
* each run's lateral offset from the expert's path where that gap occurs (positive: left of the
  expert's direction of travel), which tells a run that drifted off the expert's line from one that
  followed it into a tight spot.

``--plot`` draws one env's walls, every robot's expert path and topomap nodes, and the runs of the
first trial's building, over the window ``x0,x1,y0,y1`` [m]. The gaps are the simulator's own
footprint separations (``DiffDriveRobot.gaps``, what its contact test reads), so a gap of 0 is a contact.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_safernav.sim.env import CorridorTask
from lerobot_safernav.sim.evaluation.benchmark import (
    BenchmarkSettings,
    _task_settings,
    static_scenario,
    trial_seeds,
)
from lerobot_safernav.sim.evaluation.benchmark_report import _pyplot
from lerobot_safernav.sim.world.geometry import rect_corners
from lerobot_safernav.sim.world.robot import DiffDriveRobot
from lerobot_safernav.sim.world.scene import KIND_WALL

ROBOT_COLORS = {"robomaster": "tab:green", "turtlebot4": "tab:red", "locobot": "tab:blue"}


def wall_gaps(task: CorridorTask, poses: np.ndarray) -> np.ndarray:
    """(T,) smallest gap [m] between the robot's footprint at each (x, y, yaw) pose and any wall."""
    walls = np.array([i for i, box in enumerate(task.layout.world.boxes) if box.kind == KIND_WALL])
    robot = DiffDriveRobot(task.robot_spec, poses[0])
    return np.array([robot.gaps(task.layout.world, pose, walls).min() for pose in poses])


def headings(path: np.ndarray) -> np.ndarray:
    return np.arctan2(np.gradient(path[:, 1]), np.gradient(path[:, 0]))


def lateral_offset(path: np.ndarray, point: np.ndarray) -> float:
    """Signed distance [m] of ``point`` from the polyline ``path`` (left of its direction positive)."""
    i = int(np.argmin(np.linalg.norm(path - point, axis=1)))
    j = min(i + 1, len(path) - 1)
    i = j - 1
    direction = path[j] - path[i]
    direction /= np.linalg.norm(direction)
    rel = point - path[i]
    return float(direction[0] * rel[1] - direction[1] * rel[0])


def trial_task(settings: BenchmarkSettings, env: str, robot: str, trial: int) -> CorridorTask:
    task = CorridorTask(static_scenario(env.lower(), settings), robot, _task_settings(settings, 64, 85))
    obstacle_seed, start_seed, _ = trial_seeds(settings.seed, env.upper(), trial + 1)[trial]
    task.reset(obstacle_seed, np.random.default_rng(start_seed))
    return task


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("benchmark_dir", type=Path)
    parser.add_argument("--plot", help="ENV:x0,x1,y0,y1, e.g. te:-1,4,-12,-7")
    parser.add_argument("--plot-out", type=Path)
    args = parser.parse_args()
    path = args.benchmark_dir / "results.json"
    if not path.is_file():
        raise SystemExit(f"{path}: not found (give a folder written by safernav-sim benchmark)")
    report = json.loads(path.read_text())
    episodes = report["episodes"]
    if episodes and "trajectory" not in episodes[0]:
        raise SystemExit(
            f"{path}: its episodes have no 'trajectory' (a trimmed copy); use the benchmark's own"
        )
    raw = report["settings"]
    settings = BenchmarkSettings(obstacles=raw["obstacles"], seed=raw["seed"], goal_at_m=raw.get("goal_at_m"))
    keys = sorted({(e["env"], e["robot"]) for e in episodes})
    for env, robot in keys:
        runs = [e for e in episodes if e["env"] == env and e["robot"] == robot]
        task = trial_task(settings, env, robot, 0)
        expert = task.recorded.expert_path
        gaps = wall_gaps(task, np.column_stack([expert, headings(expert)]))
        k = int(gaps.argmin())
        print(
            f"{env} {robot} (footprint {2 * task.robot_spec.half_size[0]:.3f} x {2 * task.robot_spec.half_size[1]:.3f} m): "
            f"expert's smallest wall gap {gaps[k]:.3f} m at ({expert[k, 0]:.2f}, {expert[k, 1]:.2f})"
        )
        for run in runs:
            task = trial_task(settings, env, robot, run["trial"])
            poses = np.asarray(run["trajectory"], dtype=float)
            run_gaps = wall_gaps(task, poses)
            j = int(run_gaps.argmin())
            offset = lateral_offset(task.recorded.expert_path, poses[j, :2])
            print(
                f"  trial {run['trial']}: {run['wall_contacts']} wall contacts, smallest gap {max(run_gaps[j], 0):.3f} m "
                f"at ({poses[j, 0]:.2f}, {poses[j, 1]:.2f}), step {j} of {len(poses)}, "
                f"{offset:+.2f} m off the expert's path; {run['end_reason']}"
            )
    if args.plot:
        env, window = args.plot.split(":")
        x0, x1, y0, y1 = (float(v) for v in window.split(","))
        plt = _pyplot()
        fig, ax = plt.subplots(figsize=(7, 7))
        for n, robot in enumerate(sorted({r for e, r in keys if e == env.upper()})):
            task = trial_task(settings, env, robot, 0)
            if n == 0:
                for box in task.layout.world.boxes:
                    corners = rect_corners(
                        np.asarray(box.center)[None], np.asarray(box.half_size)[None], np.array([box.yaw])
                    )[0]
                    ax.fill(corners[:, 0], corners[:, 1], color="0.6")
            color = ROBOT_COLORS.get(robot)
            expert, nodes = task.recorded.expert_path, task.recorded.node_poses
            ax.plot(expert[:, 0], expert[:, 1], "--", color=color, lw=1, label=f"{robot}: expert")
            ax.plot(nodes[:, 0], nodes[:, 1], ".", color=color, ms=4)
            for run in (e for e in episodes if e["env"] == env.upper() and e["robot"] == robot):
                poses = np.asarray(run["trajectory"])
                ax.plot(poses[:, 0], poses[:, 1], color=color, lw=0.7)
        ax.set(xlim=(x0, x1), ylim=(y0, y1), aspect="equal", xlabel="x [m]", ylabel="y [m]")
        ax.set_title(f"{env.upper()}: runs (solid), expert paths (dashed), topomap nodes (dots)", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        out = args.plot_out or args.benchmark_dir / f"wall_gaps_{env}.png"
        fig.savefig(out, dpi=110)
        print(f"plot: {out}")


if __name__ == "__main__":
    main()
