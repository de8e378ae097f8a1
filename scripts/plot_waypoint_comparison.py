"""One picture of ``blend_sweep.py`` runs of several fine-tunes at two controller waypoints: collisions
per run of each blend setting, side by side per fine-tune, with each waypoint's baseline as a line.

    .venv/bin/python scripts/plot_waypoint_comparison.py --out <file.png> \
        --run "1000, 0.5" <waypoint-2 sweep.json> <waypoint-1 sweep.json> [--run ...]

The sweeps are ``<out>/sweep.json`` files of ``blend_sweep.py``; a sweep written before it recorded
its waypoint counts as the study's (ViNT's 2). Each run's two sweeps must hold the same settings and
the same corridors (the same number of trials and seed), or the script stops naming the file.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

STUDY_WAYPOINT = 2  # ViNT's navigate.py default, what blend_sweep.py ran before it recorded one


def load_sweep(path: Path) -> dict:
    """A sweep.json with its waypoint filled in, so old and new sweeps read alike."""
    if not path.is_file():
        raise SystemExit(f"{path}: no such sweep.json (a blend_sweep.py --out folder holds one)")
    sweep = json.loads(path.read_text())
    sweep.setdefault("waypoint_index", STUDY_WAYPOINT)
    if sweep.get("baseline"):
        sweep["baseline"].setdefault("waypoint_index", sweep["waypoint_index"])
    return sweep


def paired_rows(label: str, sweeps: list[dict], paths: list[Path]) -> dict[str, list[dict]]:
    """Each setting's rows, one per sweep, checked to be the same setting on the same corridors."""
    names = [[r["setting"] for r in s["rows"]] for s in sweeps]
    common = [n for n in names[0] if all(n in other for other in names[1:])]
    if not common:
        raise SystemExit(f"--run {label!r}: {paths[0]} and {paths[1]} share no setting")
    for sweep, path in zip(sweeps[1:], paths[1:]):
        if (sweep["seed"], sweep["rows"][0]["trials"]) != (sweeps[0]["seed"], sweeps[0]["rows"][0]["trials"]):
            raise SystemExit(f"--run {label!r}: {path} is on other corridors (seed, trials) than {paths[0]}")
    return {name: [next(r for r in s["rows"] if r["setting"] == name) for s in sweeps] for name in common}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--run", nargs=3, action="append", required=True, metavar=("LABEL", "SWEEP_A", "SWEEP_B")
    )
    parser.add_argument("--out", required=True, help="the PNG to write")
    args = parser.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = []
    for label, *files in args.run:
        paths = [Path(f) for f in files]
        sweeps = [load_sweep(p) for p in paths]
        runs.append((label, sweeps, paired_rows(label, sweeps, paths)))
    settings = [name for name in runs[0][2] if all(name in r[2] for r in runs)]
    waypoints = [s["waypoint_index"] for s in runs[0][1]]
    fig, axes = plt.subplots(1, len(settings), figsize=(4.2 * len(settings), 3.8), sharey=True, squeeze=False)
    bases = [s["baseline"] for s in runs[0][1] if s.get("baseline")]
    width = 0.38
    colors = ("tab:gray", "tab:red")
    for ax, name in zip(axes[0], settings):
        x = np.arange(len(runs))
        for k, waypoint in enumerate(waypoints):
            values = [r[2][name][k]["collisions_per_run"] for r in runs]
            bars = ax.bar(x + (k - 0.5) * width, values, width, color=colors[k], label=f"waypoint {waypoint}")
            for bar, r in zip(bars, runs):
                row = r[2][name][k]
                ax.text(
                    bar.get_x() + width / 2, bar.get_height() + 0.02, f"{100 * row['goals'] / row['trials']:.0f}",
                    ha="center", fontsize=6,
                )  # fmt: skip
            base = runs[0][1][k].get("baseline")
            if base:
                ax.axhline(
                    base["collisions_per_run"], color=colors[k], ls="--", lw=1,
                    label=f"{base['method']}, waypoint {base['waypoint_index']}: {base['collisions_per_run']:.2f}",
                )  # fmt: skip
        if bases:
            best = min(bases, key=lambda b: b["collisions_per_run"])
            ax.axhline(
                best["collisions_per_run"] / 3, color="black", ls=":", lw=1,
                label=f"G4: a third of {best['method']}'s at waypoint {best['waypoint_index']}",
            )  # fmt: skip
        ax.set_xticks(x, [r[0] for r in runs], fontsize=7)
        ax.set_title(f"blend setting '{name}'", fontsize=9)
        ax.set_xlabel("fine-tune (training seed, safe_beta); goal % above each bar", fontsize=7)
    axes[0][0].set_ylabel("collisions per run")
    axes[0][-1].legend(fontsize=7, loc="upper right")
    top = max(b.get_height() for ax in axes[0] for b in ax.patches)
    axes[0][0].set_ylim(0, 1.7 * max(top, *(b["collisions_per_run"] for b in bases)))
    trials = runs[0][2][settings[0]][0]["trials"]
    fig.suptitle(
        f"SAFER-Nav on random box corridors (seed {runs[0][1][0]['seed']}, {trials} corridors)", fontsize=9
    )
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    plt.close(fig)
    print(args.out)


if __name__ == "__main__":
    main()
