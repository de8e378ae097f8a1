"""The benchmark's tables (the paper's Tables 1-2, the ablation and run details) and plots (the
goal-rate vs collisions scatter of its Fig. 4, per-trial trajectories over the corridor map), and the
paths the reports record (:func:`report_path`)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .methods import METHODS, ROBOT_LABELS, SCENARIO_LABELS
from .runner import EpisodeResult


def repository_root() -> Path:
    """The checkout this package runs from (the folder holding its ``pyproject.toml``), or the working
    directory when the package is installed rather than checked out."""
    checkout = Path(__file__).resolve().parents[3]
    return checkout if (checkout / "pyproject.toml").is_file() else Path.cwd()


def report_path(path: str | Path, root: str | Path | None = None) -> str:
    """``path`` as a report records it: relative to ``root`` (default :func:`repository_root`), with
    ``/`` separators, so that committed reports name no machine's folders (a path outside the root
    starts with ``..``). A relative ``path`` is taken from the working directory, as the command read it;
    one on another drive than the root (Windows) stays as it is."""
    root = Path(root) if root is not None else repository_root()
    try:
        relative = os.path.relpath(os.path.abspath(path), os.path.abspath(root))
    except ValueError:
        return str(path)
    return Path(relative).as_posix()


def relative_paths(value, root: str | Path | None = None):
    """``value`` (JSON-like: dicts, lists, strings, numbers) with every absolute path string replaced by
    its :func:`report_path`."""
    if isinstance(value, dict):
        return {k: relative_paths(v, root) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [relative_paths(v, root) for v in value]
    if isinstance(value, str | Path) and os.path.isabs(value):
        return report_path(value, root)
    return value


def _num(value: float | None, std: float | None = None, digits: int = 2) -> str:
    if value is None:
        return "N/A"
    return f"{value:.{digits}f}" + (f" ± {std:.{digits}f}" if std is not None else "")


def static_table(static: dict, methods: list[str], robots: list[str], envs: list[str]) -> str:
    """Table 1 of the paper: per robot, one row per method, goal % / #coll. / distance / time per env."""
    envs_up = [e.upper() for e in envs]
    header = (
        "| **Robot & Model** | "
        + " | ".join(f"{e} Goal% | {e} #Coll. | {e} Dist. (m) | {e} Time (s)" for e in envs_up)
        + " |"
    )
    lines = [
        "**Table 1.** Static obstacles: goal arrival rate (%), collisions per run (contacts with obstacles; wall "
        "contacts are in the run details), distance (m) and completion time (s), the last three over the "
        "successful runs (N/A: no successful run).",
        "",
        header,
        "|" + "---|" * (1 + 4 * len(envs)),
    ]
    for robot in robots:
        lines.append(f"| **{ROBOT_LABELS.get(robot, robot)}** |" + " |" * (4 * len(envs)))
        for method in methods:
            cells = []
            for env in envs_up:
                a = static[robot][env][method]
                cells += [
                    f"{100 * a['goal_rate']:.0f}",
                    _num(a["collisions_per_success"]),
                    _num(a["distance_mean"], a["distance_std"]),
                    _num(a["time_mean"], a["time_std"]),
                ]
            lines.append(f"| {METHODS[method].label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def moving_obstacle_cell(a: dict) -> str:
    """One Table 2 cell: trials with a collision with the moving obstacle out of the trials that met it,
    and how many trials ended before it came within view."""
    cell = f"{a['trials_with_moving_obstacle_collision']}/{a['moving_obstacle_met']}"
    if a["moving_obstacle_not_reached"]:
        cell += f" ({a['moving_obstacle_not_reached']} not reached)"
    return cell


def dynamic_table(dynamic: dict, methods: list[str], robot: str, scenarios: list[str]) -> str:
    """Table 2 of the paper: trials with a collision with the moving obstacle, out of the trials that
    met it (it came within view, or was touched), per dynamic scenario; trials that ended before it came
    within view are counted as "not reached", not as safe."""
    lines = [
        f"**Table 2.** Dynamic obstacle (CY, {ROBOT_LABELS.get(robot, robot)}): trials with a collision with the moving "
        "obstacle, out of the trials that met it; not reached: trials that ended before it came within view. "
        "Wall contacts are in the run details.",
        "",
        "| **Model** | " + " | ".join(SCENARIO_LABELS.get(s, s) for s in scenarios) + " |",
        "|" + "---|" * (1 + len(scenarios)),
    ]
    for method in methods:
        cells = [moving_obstacle_cell(dynamic[robot][s][method]) for s in scenarios]
        lines.append(f"| {METHODS[method].label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ablation_table(static: dict, methods: list[str], robots: list[str], envs: list[str]) -> str:
    """The ablation (paper §5.4): successful trials out of N and collisions per run (all runs)."""
    variants = [m for m in ("safernav", "safernav-direct", "safernav-seg") if m in methods]
    envs_up = [e.upper() for e in envs]
    lines = [
        "**Ablation.** Successful trials out of N, and collisions per run over all runs.",
        "",
        "| **Robot & Variant** | " + " | ".join(f"{e} goal | {e} #Coll./run" for e in envs_up) + " |",
        "|" + "---|" * (1 + 2 * len(envs)),
    ]
    for robot in robots:
        for method in variants:
            cells = []
            for env in envs_up:
                a = static[robot][env][method]
                cells += [f"{a['successes']}/{a['trials']}", _num(a["collisions_per_run"])]
            lines.append(
                f"| {ROBOT_LABELS.get(robot, robot)}: {METHODS[method].label} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines)


def _interval(ci: tuple[float, float], scale: float = 1.0, digits: int = 2) -> str:
    low, high = ci
    if math.isnan(low):
        return "N/A"
    return f"[{scale * low:.{digits}f}, {scale * high:.{digits}f}]"


def details_table(groups: dict[tuple[str, str, str], dict]) -> str:
    """Every (robot, env, method): successes with a 95 % Wilson interval, collisions per run over all
    runs with a 95 % bootstrap interval, SPL, and how the runs ended."""
    lines = [
        "**Run details.** Goal rate with its 95 % Wilson interval; collisions (with obstacles) and wall contacts per "
        "run over all runs with 95 % bootstrap intervals; SPL (success weighted by path length, L = the planner's path around the static "
        "obstacles); end reasons: goal_node (claimed within 0.75 m of the goal), false_arrival (claimed farther), "
        "stuck, timeout, policy_nan (the policy's output was not finite).",
        "",
        "| Robot | Env | Method | Goal | Goal % [95 % CI] | #Coll./run [95 % CI] | wall contacts/run [95 % CI] | SPL "
        "| trials with coll. | end reasons |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (robot, env, method), a in groups.items():
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(a["end_reasons"].items()))
        lines.append(
            f"| {ROBOT_LABELS.get(robot, robot)} | {env} | {METHODS[method].label} | {a['successes']}/{a['trials']} | "
            f"{100 * a['goal_rate']:.0f} {_interval(a['goal_rate_ci95'], 100, 0)} | "
            f"{_num(a['collisions_per_run'])} {_interval(a['collisions_per_run_ci95'])} | "
            f"{_num(a['wall_contacts_per_run'])} {_interval(a['wall_contacts_per_run_ci95'])} | {_num(a['spl'])} | "
            f"{a['trials_with_collision']}/{a['trials']} | {reasons} |"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Plots


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def scatter_collisions(aggregate: dict) -> float:
    """The scatter's x of one method in one setting: collisions per successful run (the table's
    #Coll.), or per run where no run succeeded (a hollow marker)."""
    if aggregate["collisions_per_success"] is None:
        return aggregate["collisions_per_run"] or 0.0
    return aggregate["collisions_per_success"]


def save_scatter(path: Path, static: dict, methods: list[str], robots: list[str], envs: list[str]) -> None:
    """Goal rate vs collisions per run, one panel per robot x env (paper Fig. 4). Filled markers:
    collisions over successful runs (the table's #Coll.); hollow: no successful run, collisions
    over all runs. Markers are dodged sideways by 2.5 % of the axis so that equal points stay visible."""
    plt = _pyplot()
    panels = [(robot, env.upper()) for env in envs for robot in robots]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.0 * len(panels) + 1.0, 3.4), squeeze=False)
    # the axis spans what is drawn: the successful runs' collisions can exceed every mean over all runs
    x_max = max([1.0] + [scatter_collisions(static[r][e][m]) for r, e in panels for m in methods])
    dodge = 0.025 * x_max  # methods at the same point stay visible side by side
    for ax, (robot, env) in zip(axes[0], panels):
        for i, method in enumerate(methods):
            a, spec = static[robot][env][method], METHODS[method]
            hollow = a["collisions_per_success"] is None
            x = scatter_collisions(a) + (i - (len(methods) - 1) / 2) * dodge
            ax.scatter(
                [x],
                [100 * a["goal_rate"]],
                marker=spec.marker,
                s=90 if spec.marker == "*" else 55,
                facecolors="none" if hollow else spec.color,
                edgecolors=spec.color,
                linewidths=1.5,
                zorder=3,
            )
        ax.set_title(f"{ROBOT_LABELS.get(robot, robot)} ({env})", fontsize=10)
        ax.set_xlim(-0.1 * x_max, 1.1 * x_max)
        ax.set_ylim(-5, 105)
        ax.grid(True, linestyle=":")
        ax.set_xlabel("collisions per run", fontsize=9)
    axes[0][0].set_ylabel("goal arrival rate (%)", fontsize=9)
    handles = [
        plt.Line2D(
            [],
            [],
            linestyle="",
            marker=METHODS[m].marker,
            color=METHODS[m].color,
            markersize=8,
            label=METHODS[m].label,
        )
        for m in methods
    ]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(methods), 3), fontsize=8, frameon=False)
    fig.suptitle(
        "Static obstacles: goal rate vs collisions per run (hollow: no successful run, x over all runs)",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.08 + 0.06 * ((len(methods) + 2) // 3), 1, 0.93))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def draw_map(ax, layout, nodes: np.ndarray | None = None) -> None:
    """Top-down corridor: walls dark grey, boxes light grey, the moving robot light blue (at its
    start), the centreline, the topomap nodes, start and goal. Neutral colours, so that the methods'
    colours stand out."""
    from matplotlib.patches import Polygon

    from lerobot_safernav.sim.world.geometry import rect_corners
    from lerobot_safernav.sim.world.scene import KIND_BOX, KIND_ROBOT

    for box in layout.world.boxes:
        corners = rect_corners(box.center, box.half_size, np.array([box.yaw]))[0]
        if box.kind == KIND_BOX:
            ax.add_patch(Polygon(corners, closed=True, facecolor="0.78", edgecolor="0.2", lw=0.8, zorder=2))
        elif box.kind == KIND_ROBOT:
            ax.add_patch(
                Polygon(corners, closed=True, facecolor="lightsteelblue", edgecolor="navy", lw=0.8, zorder=2)
            )
        else:
            ax.add_patch(Polygon(corners, closed=True, facecolor="0.35", edgecolor="none", zorder=2))
    ax.plot(
        layout.route[:, 0],
        layout.route[:, 1],
        "--",
        color="0.55",
        lw=0.7,
        label="corridor centreline",
        zorder=1,
    )
    if nodes is not None:
        ax.plot(nodes[:, 0], nodes[:, 1], ".", color="0.45", ms=3, label="topomap nodes", zorder=3)
        ax.plot(*nodes[-1, :2], "*", color="gold", mec="k", ms=15, label="goal node", zorder=7)
    ax.plot(*layout.start_pose[:2], "^", color="w", mec="k", ms=8, label="start", zorder=7)
    ax.set_aspect("equal")


def plot_extent(
    layout, results: list[EpisodeResult], nodes: np.ndarray | None, margin: float = 1.2
) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1): the topomap's route and every run with a margin, within the world's bounds
    (a shortened route is shown, not the whole corridor)."""
    points = [r.trajectory[:, :2] for r in results] + [r.obstacle_xy for r in results if len(r.obstacle_xy)]
    if nodes is not None:
        points.append(nodes[:, :2])
    points = np.concatenate(points) if points else layout.route
    wx0, wy0, wx1, wy1 = layout.world.bounds()
    lo, hi = points.min(axis=0) - margin, points.max(axis=0) + margin
    return max(lo[0], wx0 - 0.2), min(hi[0], wx1 + 0.2), max(lo[1], wy0 - 0.2), min(hi[1], wy1 + 0.2)


def save_trajectories(
    path: Path, layout, results: list[EpisodeResult], title: str, nodes: np.ndarray | None = None
) -> None:
    """Every method's path in one trial over the top-down corridor map (``layout``: the trial's)."""
    plt = _pyplot()
    if layout.dynamic is not None:  # drawn where it started; each run's path of it is drawn below
        layout.world.set_box_pose(layout.dynamic.object_id, layout.dynamic.start, layout.dynamic.yaw)
    x0, x1, y0, y1 = plot_extent(layout, results, nodes)
    width = 7.5
    map_height = width * (y1 - y0) / max(x1 - x0, 1e-6)
    legend_height = 0.22 * (len(results) + 6)
    fig, ax = plt.subplots(figsize=(width, min(max(map_height, 3.0), 10.0) + legend_height))
    draw_map(ax, layout, nodes)
    for r in results:
        m = METHODS[r.method]
        outcome = "goal" if r.success else r.end_reason
        label = f"{m.label}: {outcome}, {r.collisions} coll., {r.wall_contacts} wall, {r.path_length:.1f} m, {r.time:.0f} s"
        ax.plot(r.trajectory[:, 0], r.trajectory[:, 1], "-", color=m.color, lw=1.8, label=label, zorder=5)
        ax.plot(*r.trajectory[-1, :2], "o", color=m.color, mec="k", ms=6, zorder=6)
        for points, marker, size, width in (
            (r.collision_points, "x", 10, 2.5),  # obstacle collisions
            (r.wall_contact_points, "+", 9, 1.5),
        ):
            if len(points):
                ax.plot(points[:, 0], points[:, 1], marker, color=m.color, ms=size, mew=width, zorder=6)
        if len(r.obstacle_xy):  # where the moving robot went in this run (it reacts to the ego robot)
            ax.plot(r.obstacle_xy[:, 0], r.obstacle_xy[:, 1], "-", color=m.color, lw=5, alpha=0.25, zorder=4)
            ax.plot(*r.obstacle_xy[-1], "s", color=m.color, mec="navy", ms=8, alpha=0.8, zorder=6)
    ax.plot([], [], "x", color="k", ms=8, mew=2, label="collision onset (obstacle)")
    ax.plot([], [], "+", color="k", ms=8, mew=1.5, label="wall contact onset")
    ax.plot([], [], "o", color="w", mec="k", ms=6, label="end of run")
    if layout.dynamic is not None:
        ax.plot(
            [],
            [],
            "-",
            color="k",
            lw=5,
            alpha=0.25,
            label="moving robot's path in that run (square: its end)",
        )
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=1, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
