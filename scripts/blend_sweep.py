"""SAFER-Nav's inference blending (paper §4.6) swept in closed loop on randomized corridors with boxes.

    .venv/bin/python scripts/blend_sweep.py --safernav <pretrained_model> --out <dir> \
        [--baseline gnm=<pretrained_model>] [--trials 50] [--seed 1] [--waypoint-index 1] \
        [--setting paper:] [--setting g06:blend_gamma_max=0.6] ...

The blend (eta, gamma_max, delta) acts only at inference, so one trained checkpoint serves every
setting: each ``--setting NAME:key=value,...`` becomes a copy of the checkpoint folder whose
``config.json`` has those fields changed (the weights and processor files are linked, not copied),
run by ``run_benchmark`` on the study's random env (RoboMaster, OOD boxes, privileged localization,
8-16 m routes). A setting whose ``results.json`` exists is not run again, so an interrupted sweep
resumes. Choose on a seed other than the study's (0) so the study's 100 corridors stay held out.
``--baseline TYPE=PATH`` runs that policy once on the same corridors, so each setting's collisions
per run read against it (G4: at least its goal rate with at most a third of its collisions).
``--waypoint-index`` changes which predicted waypoint the PD controller follows, for the baseline and
every setting alike (the study's full scale's, ``StudyScale.waypoint_index``: 1, 0.4 m ahead at 0.2 m
spacing, since ``2027d55``; the sweeps committed before it ran at ViNT's 2, so ``--waypoint-index 2``
repeats them).
Every collision onset is put down to a box or a wall (the nearest surface of the trial's layout, rebuilt
from its obstacle seed). Writes ``<out>/sweep.json``, ``<out>/sweep.md`` (goal rate, collisions per run,
the ratio to the baseline's with a paired-bootstrap 95 % interval) and ``<out>/sweep.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

import lerobot_safernav  # noqa: F401  (registers the policy types)
from lerobot_safernav.sim.env import trial_layouts
from lerobot_safernav.sim.evaluation.benchmark import BenchmarkSettings, run_benchmark, static_scenario
from lerobot_safernav.sim.evaluation.stats import paired_ratio_interval
from lerobot_safernav.sim.evaluation.study import Study
from lerobot_safernav.sim.evaluation.study_scales import SCALES
from lerobot_safernav.sim.world.geometry import nearest_box

BLEND_FIELDS = ("blend_eta", "blend_gamma_max", "blend_delta")
EPISODE_FIELDS = ("trial", "obstacle_seed", "success", "end_reason", "collisions", "steps", "progress")


def parse_setting(text: str) -> tuple[str, dict[str, float]]:
    """``NAME:key=value,...`` -> (NAME, {key: value}); keys must be blend fields."""
    name, _, body = text.partition(":")
    if not name:
        raise SystemExit(f"--setting {text!r}: expected NAME:key=value,... (NAME may not be empty)")
    fields = {}
    for item in filter(None, body.split(",")):
        key, sep, value = item.partition("=")
        if not sep or key not in BLEND_FIELDS:
            raise SystemExit(f"--setting {text!r}: {item!r} is not one of {', '.join(BLEND_FIELDS)}=<number>")
        fields[key] = float(value)
    return name, fields


def setting_checkpoint(source: Path, target: Path, fields: dict[str, float]) -> Path:
    """A checkpoint folder at ``target`` that is ``source`` with ``fields`` changed in config.json."""
    target.mkdir(parents=True, exist_ok=True)
    for item in source.iterdir():
        if item.name != "config.json" and not (target / item.name).exists():
            (target / item.name).symlink_to(item.resolve())
    config = json.loads((source / "config.json").read_text())
    config.update(fields)
    (target / "config.json").write_text(json.dumps(config, indent=2))
    return target


def corridor_settings(
    trials: int, seed: int, length: tuple[float, float], waypoint_index: int | None = None
) -> BenchmarkSettings:
    """The study's ``random`` stage (full scale) with these trials, seed and route lengths (and the
    controller's waypoint, when given; else the full scale's)."""
    study = Study(SCALES["full"], out=Path("."), work=Path("."), seed=seed)
    settings = study.random_settings(trials=trials, random_length_range=length)
    if waypoint_index is not None:
        settings = dataclasses.replace(settings, waypoint_index=waypoint_index)
    return settings


def collision_surfaces(episodes: list[dict], settings: BenchmarkSettings) -> dict[str, int]:
    """Collision onsets by the surface nearest the robot's centre there: an obstacle box or a wall."""
    spec = static_scenario("random", settings)
    counts = {"box": 0, "wall": 0}
    for episode in episodes:
        if not episode["collision_points"]:
            continue
        _, layout = trial_layouts(spec, episode["obstacle_seed"])
        points = np.asarray(episode["collision_points"])[:, :2]
        boxes = layout.world.boxes
        for nearest in nearest_box(points, boxes):
            counts["box" if boxes[nearest].object_id in layout.obstacle_ids else "wall"] += 1
    return counts


def check_same_settings(results_file: Path, stored: dict, settings: BenchmarkSettings) -> None:
    """A resumed run must be the one asked for: stop, naming the field, where ``results_file`` was run
    with other benchmark settings (another waypoint, seed or trial count), instead of reading it as
    this sweep's."""
    wanted = json.loads(json.dumps(dataclasses.asdict(settings)))  # tuples as the stored lists
    for key, value in wanted.items():
        if key in stored and stored[key] != value:
            raise SystemExit(
                f"{results_file}: run with {key}={stored[key]!r}, this sweep asks {key}={value!r} "
                "(another --out, or delete that folder to run it again)"
            )


def run_once(
    method: str, checkpoint: Path, settings: BenchmarkSettings, out: Path
) -> tuple[dict, list[dict]]:
    """``method``'s row on ``settings`` and its episodes (run unless ``out/results.json`` exists, so a
    sweep resumes)."""
    results_file = out / "results.json"
    if not results_file.exists():
        start = time.time()
        run_benchmark({method: str(checkpoint)}, [method], settings, out)
        print(f"{out.name}: {time.time() - start:.0f} s", flush=True)
    results = json.loads(results_file.read_text())
    check_same_settings(results_file, results["settings"], settings)
    episodes = results["episodes"]
    row = {
        "trials": len(episodes),
        "goals": sum(e["success"] for e in episodes),
        "collisions_per_run": sum(e["collisions"] for e in episodes) / len(episodes),
        "runs_with_collision": sum(e["collisions"] > 0 for e in episodes),
        "onsets_at": collision_surfaces(episodes, settings),
        # per corridor, so the ratios and their intervals can be recomputed without the (large) results.json
        "episodes": [{key: e[key] for key in EPISODE_FIELDS} for e in episodes],
    }
    return row, episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--safernav", required=True, help="a trained safernav pretrained_model folder")
    parser.add_argument("--out", required=True)
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument(
        "--seed", type=int, default=1, help="corridors and boxes (the study's held-out set: 0)"
    )
    parser.add_argument("--length", type=float, nargs=2, default=(8.0, 16.0), help="route lengths [m]")
    parser.add_argument(
        "--waypoint-index",
        type=int,
        default=None,
        help="the predicted waypoint ViNT's PD controller follows, for the baseline and every setting "
        "(default: the study's full scale's, 1)",
    )
    parser.add_argument(
        "--baseline-waypoint-index",
        type=int,
        default=None,
        help="the baseline's own waypoint, to compare each method at its own controller setting "
        "(default: --waypoint-index)",
    )
    parser.add_argument("--setting", action="append", default=[], help="NAME:key=value,... (repeatable)")
    parser.add_argument(
        "--baseline", help="TYPE=PATH: a policy run once on the same corridors (e.g. gnm=...)"
    )
    args = parser.parse_args()
    source = Path(args.safernav)
    if not (source / "config.json").is_file():
        raise SystemExit(f"--safernav {source}: no config.json (expected a pretrained_model folder)")
    settings = [parse_setting(s) for s in args.setting] or [("paper", {})]
    out = Path(args.out)
    bench = corridor_settings(args.trials, args.seed, tuple(args.length), args.waypoint_index)
    baseline = None
    if args.baseline:
        method, sep, path = args.baseline.partition("=")
        if not sep or not (Path(path) / "config.json").is_file():
            raise SystemExit(f"--baseline {args.baseline!r}: expected TYPE=PATH to a pretrained_model folder")
        baseline_bench = bench
        if args.baseline_waypoint_index is not None:
            baseline_bench = dataclasses.replace(bench, waypoint_index=args.baseline_waypoint_index)
        row, baseline_episodes = run_once(method, Path(path), baseline_bench, out / f"baseline_{method}")
        baseline = {"method": method, "waypoint_index": baseline_bench.waypoint_index, **row}
    rows = []
    for name, fields in settings:
        checkpoint = setting_checkpoint(source, out / "checkpoints" / name, fields)
        config = json.loads((checkpoint / "config.json").read_text())
        row, episodes = run_once("safernav", checkpoint, bench, out / name)
        if baseline:
            if [e["obstacle_seed"] for e in episodes] != [e["obstacle_seed"] for e in baseline_episodes]:
                raise SystemExit(f"{out / name}: other corridors than {out}/baseline_{baseline['method']}")
            row["collisions_vs_baseline"] = row["collisions_per_run"] / baseline["collisions_per_run"]
            row["collisions_vs_baseline_ci95"] = paired_ratio_interval(
                [e["collisions"] for e in episodes], [e["collisions"] for e in baseline_episodes]
            )
        rows.append({"setting": name, **{key: config[key] for key in BLEND_FIELDS}, **row})
    (out / "sweep.json").write_text(
        json.dumps(
            {
                "seed": args.seed,
                "length": list(args.length),
                "waypoint_index": bench.waypoint_index,
                "baseline": baseline,
                "rows": rows,
            },
            indent=1,
        )
    )
    lines = [
        f"Random corridors (RoboMaster, boxes, privileged localization, waypoint {bench.waypoint_index}, "
        f"seed {args.seed}, {args.trials} trials)",
        "",
        "| setting | eta | gamma_max | delta | goals | collisions per run | onsets at a box / wall "
        "| runs with a collision | collisions vs baseline [95 % paired bootstrap] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    baseline_rows = []
    if baseline:
        own = baseline["waypoint_index"] != bench.waypoint_index
        suffix = f", waypoint {baseline['waypoint_index']}" if own else ""
        label = f"{baseline['method']} (baseline{suffix})"
        baseline_rows = [{"setting": label, **baseline}]
    for r in baseline_rows + rows:
        blend = " | ".join(f"{r[key]:g}" if key in r else "" for key in BLEND_FIELDS)
        ratio = ""
        if "collisions_vs_baseline" in r:
            low, high = r["collisions_vs_baseline_ci95"]
            ratio = f"{r['collisions_vs_baseline']:.2f} [{low:.2f}, {high:.2f}]"
        lines.append(
            f"| {r['setting']} | {blend} | {r['goals']}/{r['trials']} | {r['collisions_per_run']:.2f} | "
            f"{r['onsets_at']['box']} / {r['onsets_at']['wall']} | {r['runs_with_collision']}/{r['trials']} | {ratio} |"
        )
    (out / "sweep.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot_sweep(
        out / "sweep.png",
        rows,
        baseline,
        f"waypoint {bench.waypoint_index}, seed {args.seed}, {args.trials} corridors",
    )


def plot_sweep(path: Path, rows: list[dict], baseline: dict | None, subtitle: str) -> None:
    """Collisions per run of every setting (bars, goal rate written on each), the baseline's and G4's
    third of it as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(6.0, 1.0 + 0.9 * len(rows)), 3.6))
    x = np.arange(len(rows))
    values = [r["collisions_per_run"] for r in rows]
    ax.bar(x, values, color="tab:red", alpha=0.75)
    for i, r in enumerate(rows):
        ax.text(i, values[i] + 0.03, f"{100 * r['goals'] / r['trials']:.0f} %", ha="center", fontsize=8)
    if baseline:
        level = baseline["collisions_per_run"]
        rate = 100 * baseline["goals"] / baseline["trials"]
        name = f"{baseline['method']} (waypoint {baseline['waypoint_index']})"
        ax.axhline(level, color="tab:blue", label=f"{name}: {level:.2f} ({rate:.0f} % goals)")
        ax.axhline(level / 3, color="tab:blue", ls="--", label=f"G4: a third of {baseline['method']}'s")
        ax.set_ylim(0, 1.35 * max(level, *values))  # room for the legend above the baseline's line
        ax.legend(fontsize=8, loc="upper right")
    labels = [
        f"{r['setting']}\n{r['blend_eta']:g} / {r['blend_gamma_max']:g} / {r['blend_delta']:g}" for r in rows
    ]
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_xlabel("setting, eta / gamma_max / delta (goal rate above each bar)", fontsize=8)
    ax.set_ylabel("collisions per run")
    ax.set_title(f"SAFER-Nav blend on random box corridors ({subtitle})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
