"""How a backbone's distance head localizes along a route: the predicted temporal distance of every
candidate node by its signed offset from the node the robot is really at, in G2's own trials.

    .venv/bin/python scripts/localization_probe.py --backbone old=<checkpoint> --backbone new=<checkpoint> \
        --out <dir> [--envs te,cy] [--trials 5] [--seed 0]

It runs the study's G2 gate (RoboMaster, obstacle-free TE / CY, topomap localization by the policy's
own distances, ViNT's radius 4 and close threshold 3; ``Study.benchmark_settings`` of the full scale)
one trial at a time, as ``runner.run_episodes`` steps a trial, and keeps each decision's candidate
distances with the robot's route arc. Per backbone it writes:

* ``distance_by_offset``: mean (and 10th / 90th percentile) predicted distance of the candidates k
  nodes behind (k < 0) or ahead (k > 0) of the node nearest the robot along the route, beside the true
  ``|arc gap|`` in the policy's steps: ViNT's argmin needs the node at the robot to read lowest;
* ``argmin_offset``: how often the argmin is k nodes from the robot's node (negative: behind it);
* the same two over each run's approach to the goal: its decisions in the route's last ``--end-m``
  metres up to its first collision there (where CY's goal is or is not claimed);
* each trial's end reason, as G2 counts it.

The question it answers: does the localization trail the robot because the nodes behind it read
closest (ViNT labels only goals ahead: ``goal_sampling``'s ``max_goal_behind``), and does a backbone
trained with goals behind fix that? Outputs ``probe.json`` and ``distance_by_offset.png``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

OFFSETS = range(-4, 5)


def nearest_node(node_arcs: np.ndarray, arc: float) -> int:
    """The node whose route arc is nearest ``arc``."""
    return int(np.argmin(np.abs(np.asarray(node_arcs) - arc)))


def offset_records(
    steps: list[dict], node_arcs: np.ndarray, spacing: float
) -> list[tuple[int, float, float]]:
    """(signed node offset from the robot's nearest node, predicted distance, true |arc gap| in steps)
    for every candidate of every decision; ``steps``: {"arc", "start", "distances"} per decision."""
    rows = []
    for step in steps:
        here = nearest_node(node_arcs, step["arc"])
        for i, predicted in enumerate(step["distances"]):
            node = step["start"] + i
            rows.append((node - here, float(predicted), abs(float(node_arcs[node]) - step["arc"]) / spacing))
    return rows


def argmin_offsets(steps: list[dict], node_arcs: np.ndarray) -> list[int]:
    """Signed offset of each decision's argmin candidate from the robot's nearest node."""
    return [
        step["start"] + int(np.argmin(step["distances"])) - nearest_node(node_arcs, step["arc"])
        for step in steps
    ]


def summarize(steps: list[dict], node_arcs: np.ndarray, spacing: float) -> dict:
    """``distance_by_offset`` and ``argmin_offset`` (shares) of some decisions."""
    rows = offset_records(steps, node_arcs, spacing)
    by_offset = {}
    for k in OFFSETS:
        predicted = np.array([p for o, p, _ in rows if o == k])
        truth = np.array([t for o, _, t in rows if o == k])
        if predicted.size:
            by_offset[str(k)] = {
                "n": int(predicted.size),
                "mean": round(float(predicted.mean()), 3),
                "p10": round(float(np.percentile(predicted, 10)), 3),
                "p90": round(float(np.percentile(predicted, 90)), 3),
                "true": round(float(truth.mean()), 3),
            }
    argmins = argmin_offsets(steps, node_arcs)
    counts = {str(k): argmins.count(k) for k in sorted(set(argmins))}
    total = max(len(argmins), 1)
    return {
        "decisions": len(steps),
        "distance_by_offset": by_offset,
        "argmin_offset": {k: round(v / total, 3) for k, v in counts.items()},
        "argmin_behind_share": round(sum(1 for a in argmins if a < 0) / total, 3),
    }


def run_trials(checkpoint: str, envs: list[str], trials: int, seed: int) -> dict:
    """G2's trials of one backbone, each decision's candidate distances kept."""
    from lerobot_safernav.deploy import navigation
    from lerobot_safernav.sim.env import CorridorTask
    from lerobot_safernav.sim.evaluation.adapters import LocalizationSettings, load_policy
    from lerobot_safernav.sim.evaluation.benchmark import (
        _task_settings,
        make_adapter,
        render_size,
        static_scenario,
        trial_seeds,
    )
    from lerobot_safernav.sim.evaluation.runner import apply_decision
    from lerobot_safernav.sim.evaluation.study import Study
    from lerobot_safernav.sim.evaluation.study_scales import SCALES

    study = Study(SCALES["full"], out=Path("."), work=Path("."), seed=seed)
    settings = study.benchmark_settings(localization="policy", **{**study.gate_episodes(), "trials": trials})
    policy = load_policy(checkpoint, settings.device)
    kind = policy[0].config.type
    spacing = float(policy[0].config.metric_waypoint_spacing)
    size = render_size({kind: policy})
    localization = LocalizationSettings(settings.radius, settings.close_threshold, settings.waypoint_index)
    out = {}
    for env in envs:
        label = env.upper()
        spec = static_scenario(env, settings)
        episodes = []
        for obstacle_seed, start_seed, t in trial_seeds(settings.seed, label, trials):
            task = CorridorTask(spec, "robomaster", _task_settings(settings, *size))
            adapter = make_adapter(kind, "robomaster", {kind: policy}, localization, "policy")
            task.reset(obstacle_seed, np.random.default_rng(start_seed))
            adapter.reset(task)
            goal, closest, steps = task.recorded.goal_node, 0, []
            while not task.done:
                arc = task.route_arc()
                decision = adapter.act(task.observe())
                window = navigation.candidate_window(closest, settings.radius, goal)
                if decision.distances is not None:
                    distances = np.asarray(decision.distances, dtype=float).reshape(-1)
                    if distances.size != len(window):
                        raise RuntimeError(
                            f"{distances.size} distances for the window {window} of node {closest}"
                        )
                    steps.append(
                        {
                            "arc": round(arc, 4),
                            "start": window.start,
                            "distances": distances.round(3).tolist(),
                            "collisions": int(task.collisions.count),
                        }
                    )
                closest = decision.closest_node
                apply_decision(task, decision)
            metrics = task.metrics()
            episodes.append(
                {
                    "trial": t,
                    "end_reason": metrics["end_reason"],
                    "success": metrics["is_success"],
                    "steps": steps,
                }
            )
            print(f"{label} trial {t}: {metrics['end_reason']}, {len(steps)} decisions", flush=True)
        out[label] = {"node_arcs": task.recorded.node_arcs.round(4).tolist(), "episodes": episodes}
    return {
        "spacing": spacing,
        "settings": {"radius": settings.radius, "close_threshold": settings.close_threshold},
        "envs": out,
    }


def approach(steps: list[dict], from_arc: float) -> list[dict]:
    """A run's decisions from route arc ``from_arc`` on, up to its first collision there: a robot that
    touched a wall near the goal may be turned round, and its views then say nothing of the approach."""
    end = [s for s in steps if s["arc"] >= from_arc]
    kept = []
    for step in end:
        if step["collisions"] != end[0]["collisions"]:
            break
        kept.append(step)
    return kept


def report(run: dict, end_m: float) -> dict:
    """The summaries of one backbone's trials: every decision and those in the last ``end_m`` metres."""
    result = {}
    for label, env in run["envs"].items():
        arcs = np.asarray(env["node_arcs"])
        steps = [s for e in env["episodes"] for s in e["steps"]]
        end = [s for e in env["episodes"] for s in approach(e["steps"], arcs[-1] - end_m)]
        result[label] = {
            "goals": f"{sum(e['success'] for e in env['episodes'])}/{len(env['episodes'])}",
            "end_reasons": [e["end_reason"] for e in env["episodes"]],
            "all": summarize(steps, arcs, run["spacing"]),
            f"last_{end_m:g}_m": summarize(end, arcs, run["spacing"]),
        }
    return result


def plot(reports: dict, path: Path, end_m: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({label for r in reports.values() for label in r})
    fig, axes = plt.subplots(1, 2 * len(envs), figsize=(4.2 * 2 * len(envs), 3.8), sharey=True)
    for col, (label, part) in enumerate((lab, p) for lab in envs for p in ("all", f"last_{end_m:g}_m")):
        ax = axes[col]
        for name, rep in reports.items():
            rows = rep[label][part]["distance_by_offset"]
            ks = sorted(int(k) for k in rows)
            ax.errorbar(
                ks,
                [rows[str(k)]["mean"] for k in ks],
                yerr=[
                    [rows[str(k)]["mean"] - rows[str(k)]["p10"] for k in ks],
                    [rows[str(k)]["p90"] - rows[str(k)]["mean"] for k in ks],
                ],
                marker="o",
                capsize=2,
                label=f"{name} ({rep[label]['goals']} goals)",
            )
            truth = rows
        ks = sorted(int(k) for k in truth)
        ax.plot(ks, [truth[str(k)]["true"] for k in ks], "k--", lw=1, label="true |arc gap|")
        ax.axvline(0, color="0.7", lw=0.8)
        ax.set_title(f"{label}, {'every decision' if part == 'all' else f'last {end_m:g} m, to a collision'}")
        ax.set_xlabel("candidate node - robot's node")
        if col == 0:
            ax.set_ylabel("predicted distance (steps)")
        ax.legend(fontsize=6, framealpha=0.6, loc="upper center")
    fig.suptitle("G2 trials: predicted distance of each candidate node (mean, 10-90 %)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backbone", action="append", required=True, help="NAME=CHECKPOINT (repeatable)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--envs", default="te,cy")
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--end-m", type=float, default=2.0)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    reports = {}
    for spec in args.backbone:
        name, sep, checkpoint = spec.partition("=")
        if not sep or not Path(checkpoint).is_dir():
            parser.error(f"--backbone {spec!r}: expected NAME=CHECKPOINT_DIR (an existing folder)")
        key = {
            "checkpoint": checkpoint,
            "envs": args.envs,
            "trials": args.trials,
            "seed": args.seed,
            "version": 2,
        }
        cache = out / f"trials_{name}.json"  # the trials of a backbone are kept: a rerun only re-reports
        run = json.loads(cache.read_text()) if cache.is_file() else {}
        if run.get("key") != key:
            run = {"key": key, **run_trials(checkpoint, args.envs.split(","), args.trials, args.seed)}
            cache.write_text(json.dumps(run))
        reports[name] = report(run, args.end_m)
    (out / "probe.json").write_text(json.dumps(reports, indent=1))
    plot(reports, out / "distance_by_offset.png", args.end_m)
    print(
        json.dumps(
            {
                n: {e: {k: v for k, v in r.items() if k in ("goals", "end_reasons")} for e, r in rep.items()}
                for n, rep in reports.items()
            }
        )
    )


if __name__ == "__main__":
    main()
