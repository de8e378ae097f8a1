"""Where and how a method's collisions on the randomized corridors start: the box it touched, where
that box was relative to the robot's heading, whether the camera saw it in the frames before, and the
SAFER-Nav blend weight at that moment.

    .venv/bin/python scripts/collision_anatomy.py <benchmark dir> [<benchmark dir> ...] --out <file.json>

Each ``<benchmark dir>`` holds a ``results.json`` of ``run_benchmark`` on the ``random`` env (e.g. a
``blend_sweep.py`` setting folder). Every trial's layout is rebuilt from its obstacle seed; for each
collision onset (the robot's centre when contact starts) the script finds

* the surface touched: the obstacle box or wall nearest the robot's centre (as ``blend_sweep.py``);
* its bearing: the angle between the robot's heading and the direction to the box's nearest point,
  "front" below 30 degrees, "side" 30-90, "behind" beyond (a box hit while turning or reversing);
* its share of the image in frames rendered at the poses 1, 4 and 8 steps (0.25, 1 and 2 s) before
  the onset; a box under 0.5 % of the pixels counts as out of view;
* the blend weight gamma of the last decision before the onset (NaN for methods without a blend).

The question it answers: does a collision come from a box the policy could not see (perception,
the camera's field of view), from one it saw but drove into with the blend at its maximum (the
segmentation-only branch's avoidance), or with the blend low (the obstacle analysis)?
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from lerobot_safernav.sim.env import TaskSettings, trial_layouts
from lerobot_safernav.sim.evaluation.benchmark import BenchmarkSettings, static_scenario
from lerobot_safernav.sim.world.camera import get_robot
from lerobot_safernav.sim.world.geometry import nearest_box, nearest_point_on_rect, wrap_angle
from lerobot_safernav.sim.world.render import Renderer

STEPS_BEFORE = (1, 4, 8)
VISIBLE_SHARE = 0.005
FRONT_DEG, SIDE_DEG = 30.0, 90.0


def bearing_deg(pose: np.ndarray, target: np.ndarray) -> float:
    """Angle from the pose's heading to ``target`` in degrees, in [-180, 180)."""
    return math.degrees(float(wrap_angle(math.atan2(target[1] - pose[1], target[0] - pose[0]) - pose[2])))


def onset_step(trajectory: np.ndarray, point: np.ndarray) -> int:
    """Index of the trajectory pose where the robot's centre was at the onset ``point``."""
    return int(np.argmin(np.linalg.norm(trajectory[:, :2] - point[None], axis=1)))


def episode_onsets(episode: dict, spec, renderer: Renderer) -> list[dict]:
    """One record per collision onset of ``episode`` (a ``results.json`` episode)."""
    if not episode["collision_points"]:
        return []
    _, layout = trial_layouts(spec, episode["obstacle_seed"])
    boxes = layout.world.boxes
    trajectory = np.asarray(episode["trajectory"], dtype=np.float64)
    gammas = [np.nan if g is None else float(g) for g in episode["gammas"]]
    records = []
    points = np.asarray(episode["collision_points"], dtype=np.float64)[:, :2]
    for point, nearest in zip(points, nearest_box(points, boxes), strict=True):
        step = onset_step(trajectory, point)
        box = boxes[nearest]
        touched = nearest_point_on_rect(
            point, np.asarray(box.center[:2]), np.asarray(box.half_size[:2]), box.yaw
        )
        visible = {}
        for back in STEPS_BEFORE:
            pose = trajectory[max(step - back, 0)]
            frame = renderer.render(layout.world, pose)
            visible[f"share_{back}_before"] = float(np.mean(frame.object_id == box.object_id))
        records.append(
            {
                "trial": episode["trial"],
                "step": step,
                "surface": "box" if box.object_id in layout.obstacle_ids else "wall",
                "bearing_deg": bearing_deg(trajectory[step], touched),
                "gamma": gammas[step - 1] if 0 < step <= len(gammas) else float("nan"),
                **visible,
            }
        )
    return records


def summarize(records: list[dict], gamma_max: float | None) -> dict:
    """Shares of the box onsets by bearing, by visibility before the onset and by blend weight."""
    boxes = [r for r in records if r["surface"] == "box"]
    n = len(boxes)
    if n == 0:
        return {"onsets": len(records), "box_onsets": 0}
    bearing = np.abs([r["bearing_deg"] for r in boxes])
    out = {
        "onsets": len(records),
        "box_onsets": n,
        "front": float(np.mean(bearing < FRONT_DEG)),
        "side": float(np.mean((bearing >= FRONT_DEG) & (bearing < SIDE_DEG))),
        "behind": float(np.mean(bearing >= SIDE_DEG)),
    }
    for back in STEPS_BEFORE:
        out[f"in_view_{back}_before"] = float(
            np.mean([r[f"share_{back}_before"] >= VISIBLE_SHARE for r in boxes])
        )
    out["in_view_at_none"] = float(
        np.mean([all(r[f"share_{b}_before"] < VISIBLE_SHARE for b in STEPS_BEFORE) for r in boxes])
    )
    gammas = np.array([r["gamma"] for r in boxes])
    if gamma_max is not None and np.isfinite(gammas).any():
        out["gamma_at_max"] = float(np.mean(gammas >= gamma_max - 1e-6))
        out["gamma_median"] = float(np.nanmedian(gammas))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", help="benchmark output folders with results.json")
    parser.add_argument("--out", required=True, help="JSON file for the per-onset records and summaries")
    args = parser.parse_args()
    report = {}
    for run in args.runs:
        results_file = Path(run) / "results.json"
        if not results_file.is_file():
            raise SystemExit(f"{run}: no results.json (expected a run_benchmark output folder)")
        results = json.loads(results_file.read_text())
        fields = set(BenchmarkSettings.__dataclass_fields__)
        settings = BenchmarkSettings(**{k: v for k, v in results["settings"].items() if k in fields})
        if settings.envs != ["random"]:
            raise SystemExit(f"{results_file}: envs {settings.envs}, expected the random corridors only")
        spec = static_scenario("random", settings)
        task = TaskSettings()
        renderer = Renderer(get_robot(settings.robots[0]).camera, task.height, task.width)
        config_file = Path(run).parent / "checkpoints" / Path(run).name / "config.json"
        gamma_max = json.loads(config_file.read_text())["blend_gamma_max"] if config_file.is_file() else None
        records = [rec for e in results["episodes"] for rec in episode_onsets(e, spec, renderer)]
        summary = summarize(records, gamma_max)
        report[str(run)] = {"summary": summary, "onsets": records}
        print(run, json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in summary.items()}))
    rounded = json.loads(json.dumps(report), parse_float=lambda x: round(float(x), 4))
    Path(args.out).write_text(json.dumps(rounded, indent=1))


if __name__ == "__main__":
    main()
