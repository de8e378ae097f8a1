"""Simulator throughput: rendering frames/s per camera and resolution, and env steps/s.

    .venv/bin/python bench/bench_sim.py [--frames 60] [--repeats 3]

Rendering: frames along CY's route (13 boxes, walls, door/poster panels) from each robot's camera
at 85x64 and 160x120. Env step: what a closed-loop env does per 4 Hz step (move the dynamic
obstacle, pure-pursuit command, kinematics + collision, render at 85x64), in CY with the
front-approach robot and in CY with boxes. Gym env step: ``SaferNavCorridorEnv.step`` as
``lerobot-eval`` calls it (waypoint 2 -> PD controller, kinematics + collisions, privileged subgoal,
render of image + mask, goal image copy), straight-ahead actions in TE. Each figure is the best of
``--repeats`` runs, in wall time and in process CPU time: on a shared machine the CPU figure is the
steadier one.

What the renderer was sized against (this script when the renderer was written, 2026-12-14, on the
2-core development VM): about 2-3 ms of CPU per 85x64 frame for the pinhole cameras and
~5 ms for LoCoBot's 170 degree fisheye, while a ViNT forward pass on the same CPU takes tens of
milliseconds, so rendering does not limit a closed-loop trial.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from timing import parse_args_with_tiny

from lerobot_safernav.sim.world.camera import ROBOTS
from lerobot_safernav.sim.world.expert import PurePursuit
from lerobot_safernav.sim.world.geometry import point_at_arclength
from lerobot_safernav.sim.world.layouts import cy_layout
from lerobot_safernav.sim.world.planning import plan_path
from lerobot_safernav.sim.world.render import Renderer
from lerobot_safernav.sim.world.robot import DiffDriveRobot

SIZES = [(64, 85), (120, 160)]


def best_rate(run, count: int, repeats: int) -> tuple[float, float]:
    """(wall, cpu) items per second of ``run()``, which processes ``count`` items; best of repeats."""
    wall, cpu = np.inf, np.inf
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        run()
        wall, cpu = min(wall, time.perf_counter() - w0), min(cpu, time.process_time() - c0)
    return count / wall, count / max(cpu, 1e-9)


def route_poses(layout, count: int) -> np.ndarray:
    arcs = np.linspace(0.0, layout.route_length - 0.5, count)
    points, headings = point_at_arclength(layout.route, arcs)
    return np.column_stack([points, headings])


def bench_render(frames: int, repeats: int) -> list[tuple[str, str, float, float]]:
    layout = cy_layout(0)
    poses = route_poses(layout, frames)
    rows = []
    for name, spec in ROBOTS.items():
        for height, width in SIZES:
            renderer = Renderer(spec.camera, height, width)
            renderer.render(layout.world, poses[0])  # warm-up (plane ranges cache)

            def run():
                for pose in poses:
                    renderer.render(layout.world, pose)  # noqa: B023 (run() is called in this iteration)

            rows.append((name, f"{width}x{height}", *best_rate(run, frames, repeats)))
    return rows


def bench_env(steps: int, repeats: int, scenario: str | None, render: bool) -> tuple[float, float]:
    layout = cy_layout(0, obstacles=scenario is None, dynamic=scenario)
    spec = ROBOTS["robomaster"]
    ignore = [layout.dynamic.object_id] if layout.dynamic else []
    path = plan_path(layout.world, layout.start_pose[:2], layout.goal, spec, ignore_ids=ignore)
    renderer = Renderer(spec.camera, 64, 85)

    def run():
        robot = DiffDriveRobot(spec, layout.start_pose, contact_model="slide")
        tracker = PurePursuit(path, spec)
        if layout.dynamic:
            layout.dynamic.reset(layout.world)
        for step in range(steps):
            if layout.dynamic:
                layout.dynamic.update(layout.world, step * 0.25, robot.pose, spec.half_size)
            if render:
                renderer.render(layout.world, robot.pose)
            robot.step(layout.world, *tracker.command(robot.pose), 0.25)

    return best_rate(run, steps, repeats)


def bench_gym_env(steps: int, repeats: int, layout: str = "te") -> tuple[float, float]:
    """Steps/s of the gym env with straight-ahead waypoints (episodes restart when they end)."""
    from lerobot_safernav.sim.env import SaferNavCorridorEnv

    env = SaferNavCorridorEnv(layout=layout, stuck_seconds=1e9, timeout_factor=None)
    action = np.zeros((5, 4), np.float32)
    action[:, 0], action[:, 2] = 0.1, 1.0
    action = action.reshape(-1)
    env.reset(seed=0)  # records (and caches) the topomap outside the timing

    def run():
        env.reset(seed=0)
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset(seed=0)

    return best_rate(run, steps, repeats)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=60, help="frames per render measurement")
    parser.add_argument("--steps", type=int, default=150, help="env steps per stepping measurement")
    parser.add_argument("--repeats", type=int, default=3)
    args = parse_args_with_tiny(parser, {"frames": 2, "steps": 2, "repeats": 1}, argv)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"# bench_sim: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load avg {load:.2f}, numpy {np.__version__}"
    )
    print("\nRendering (CY route, 13 boxes), best of", args.repeats)
    print(f"{'camera':<12} {'size':>8} {'frames/s wall':>14} {'frames/s cpu':>13} {'ms/frame cpu':>13}")
    for name, size, wall, cpu in bench_render(args.frames, args.repeats):
        print(f"{name:<12} {size:>8} {wall:>14.0f} {cpu:>13.0f} {1000 / cpu:>13.2f}")
    print("\nEnv stepping (robomaster, 85x64, 4 Hz steps), best of", args.repeats)
    print(f"{'scenario':<34} {'steps/s wall':>13} {'steps/s cpu':>12} {'ms/step cpu':>12}")
    for label, scenario, render in [
        ("CY boxes: render+kinematics+coll.", None, True),
        ("CY front_approach: render+...", "front_approach", True),
        ("CY boxes: kinematics+collision", None, False),
    ]:
        wall, cpu = bench_env(args.steps, args.repeats, scenario, render)
        print(f"{label:<34} {wall:>13.0f} {cpu:>12.0f} {1000 / cpu:>12.2f}")
    for label, layout in [("gym env step, TE (8 boxes)", "te"), ("gym env step, CY (13 boxes)", "cy")]:
        wall, cpu = bench_gym_env(args.steps, args.repeats, layout)
        print(f"{label:<34} {wall:>13.0f} {cpu:>12.0f} {1000 / cpu:>12.2f}")


if __name__ == "__main__":
    main()
