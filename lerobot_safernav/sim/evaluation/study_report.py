"""The study's report: ``tables.md``, ``results.json`` and ``training_curves.png`` in the study's ``--out``.

Every number comes from the files the earlier stages wrote (benchmark ``results.json``, the gates,
LeRobot's training logs, the stage markers); nothing is typed in by hand.

The baseline is the study's backbone policy (ViNT in the paper; GNM at the full scale, the one that
learns to drive when trained from scratch on a CPU), named in every line. The gates:

* G1: the trained baseline reaches >= 90 % of goals in obstacle-free TE and CY with privileged localization;
* G2: >= 80 % with its own topomap localization; G1 and G2 also ask for at most 0.1 wall contacts per run;
* G3: with out-of-distribution boxes, the baseline's goal rate and collisions per run;
* G4: SAFER-Nav reaches the goal at least as often as the baseline with <= 1/3 of its collisions per
  run, reported with both methods' route progress. It is "not meaningful" while the baseline reaches
  no goal: against one that never arrives, fewer collisions can just mean that the robot did not move.
  It is judged on the pooled static TE/CY runs of the benchmark (the paper's setting) and, where the
  ``random`` stage ran, again on its randomized held-out corridors (``g4_random``), with the paired
  bootstrap interval of the collisions ratio: where the baseline reaches no TE/CY goal, those corridors
  are where G4 means something.

Each gate's verdict is ``"passed"``, ``"not reached"`` or ``"not meaningful"``.
"""

from __future__ import annotations

import json
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lerobot_safernav.sim.evaluation.benchmark_report import relative_paths, report_path
from lerobot_safernav.sim.evaluation.stats import paired_ratio_interval

G1_MIN, G2_MIN, G4_COLLISION_RATIO = 0.9, 0.8, 1 / 3
GATE_MAX_WALL_CONTACTS = 0.1  # per run, G1 and G2: a policy that grazes the walls does not drive the route
PASSED, NOT_REACHED, NOT_MEANINGFUL = "passed", "not reached", "not meaningful"


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def commit_hash() -> str:
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            timeout=10,
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            timeout=10,
        )
        return head.stdout.strip() + (" (with uncommitted changes)" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def pooled(episodes: list[dict], method: str, **where) -> dict:
    """Goal rate, collisions per run and mean route progress [m] of ``method`` over the episodes
    matching ``where``."""
    chosen = [e for e in episodes if e["method"] == method and all(e.get(k) == v for k, v in where.items())]
    if not chosen:
        return {"trials": 0, "goal_rate": None, "collisions_per_run": None, "progress_m": None}
    return {
        "trials": len(chosen),
        "goal_rate": float(np.mean([e["success"] for e in chosen])),
        "collisions_per_run": float(np.mean([e["collisions"] for e in chosen])),
        "progress_m": float(np.mean([e["progress"] for e in chosen])),
    }


def g4_verdict(safer: dict, base: dict, label: str = "ViNT") -> tuple[str, str]:
    """(verdict, sentence) of G4 from the pooled SAFER-Nav and baseline (``label``) runs (:func:`pooled`)."""
    measured = (
        f"SAFER-Nav goal rate {100 * safer['goal_rate']:.0f} %, {safer['collisions_per_run']:.2f} collisions and "
        f"{safer['progress_m']:.1f} m route progress per run; {label} {100 * base['goal_rate']:.0f} %, "
        f"{base['collisions_per_run']:.2f} and {base['progress_m']:.1f} m"
    )
    if base["goal_rate"] == 0:
        return NOT_MEANINGFUL, (
            f"{measured}: **{NOT_MEANINGFUL}**, {label} reached no goal in {base['trials']} runs, and against a "
            "baseline that never arrives fewer collisions can just mean that the robot did not move."
        )
    goal_ok = safer["goal_rate"] >= base["goal_rate"]
    collision_ok = (
        safer["collisions_per_run"] <= G4_COLLISION_RATIO * base["collisions_per_run"]
        if base["collisions_per_run"]
        else safer["collisions_per_run"] == 0
    )
    verdict = PASSED if goal_ok and collision_ok else NOT_REACHED
    return verdict, (
        f"{measured} (goals {'at least as often' if goal_ok else 'less often'}; collisions <= 1/3 of {label}'s: "
        f"{'yes' if collision_ok else 'no'}): **{verdict}**."
    )


def gate_verdict(gate: dict, min_goal_rate: float) -> tuple[str, str]:
    """G1/G2's verdict: at least ``min_goal_rate`` of goals with at most
    :data:`GATE_MAX_WALL_CONTACTS` wall contacts per run, and the wall-contact clause of its sentence
    (empty for a gates record written before wall contacts were counted apart: goals alone then)."""
    walls = gate.get("wall_contacts_per_run")
    ok = gate["goal_rate"] >= min_goal_rate and (walls is None or walls <= GATE_MAX_WALL_CONTACTS)
    clause = (
        "" if walls is None else f", {walls:.2f} wall contacts per run (at most {GATE_MAX_WALL_CONTACTS:g})"
    )
    return (PASSED if ok else NOT_REACHED), clause


def paired_collisions(episodes: list[dict], method: str, baseline: str) -> tuple[list[float], list[float]]:
    """Collisions per run of ``method`` and ``baseline`` on the trials both ran (same robot, env and
    trial index: the same corridor, boxes and start), in one order."""

    def by_trial(name: str) -> dict:
        return {
            (e.get("robot"), e["env"], e.get("trial")): e["collisions"]
            for e in episodes
            if e["method"] == name
        }

    ours, theirs = by_trial(method), by_trial(baseline)
    shared = sorted(set(ours) & set(theirs), key=str)
    return [float(ours[k]) for k in shared], [float(theirs[k]) for k in shared]


def g4_random_line(held_out: dict, key_of_base: str, label: str) -> tuple[str | None, str | None]:
    """(verdict, line) of G4 on the ``random`` stage's corridors, or (None, None) without both methods."""
    episodes = held_out.get("episodes", [])
    base, safer = pooled(episodes, key_of_base), pooled(episodes, "safernav")
    if not (base["trials"] and safer["trials"]):
        return None, None
    verdict, sentence = g4_verdict(safer, base, label)
    ours, theirs = paired_collisions(episodes, "safernav", key_of_base)
    if sum(theirs) > 0:
        low, high = paired_ratio_interval(ours, theirs)
        sentence += (
            f" Collisions per run {sum(ours) / sum(theirs):.2f} of {label}'s, 95 % paired bootstrap "
            f"[{low:.2f}, {high:.2f}] over {len(ours)} shared corridors."
        )
    return verdict, f"- G4 on the {safer['trials']} randomized held-out corridors with OOD boxes: {sentence}"


def gate_lines(
    gates: dict | None,
    benchmark: dict | None,
    ablation: dict | None = None,
    encoders: str | None = None,
    baseline: tuple[str, str] = ("vint", "ViNT"),
    nomad_g1: dict | None = None,
    held_out: dict | None = None,
) -> tuple[list[str], dict]:
    """The gates section; ``encoders`` (e.g. "encoders: efficientnet-b0") goes into its heading,
    ``baseline`` is the backbone policy's (method key, label), ``nomad_g1`` the goal-rate summary of
    stage ``nomad``'s NoMaD in G1's trials (not a gate: G1 and G2 are the baseline's), ``held_out``
    the ``random`` stage's results (G4 again on its corridors)."""
    key_of_base, label = baseline
    lines, verdicts = [f"## Gates ({encoders})" if encoders else "## Gates", ""], {}
    if gates:
        for key, threshold, name in (
            ("g1_privileged", G1_MIN, "G1 (privileged localization, obstacle-free TE/CY)"),
            ("g2_topomap", G2_MIN, f"G2 ({label}'s topomap localization, obstacle-free TE/CY)"),
        ):
            g = gates[key]
            verdicts[key], walls = gate_verdict(g, threshold)
            lines.append(
                f"- {name}: {label} reached {g['successes']}/{g['trials']} goals ({100 * g['goal_rate']:.0f} %; "
                f"needs {100 * threshold:.0f} %){walls}: **{verdicts[key]}**. End reasons: {g['end_reasons']}."
            )
    if nomad_g1:
        lines.append(
            f"- NoMaD (stage nomad, trained as {label} is) in G1's trials: {nomad_g1['successes']}/"
            f"{nomad_g1['trials']} goals ({100 * nomad_g1['goal_rate']:.0f} %). End reasons: {nomad_g1['end_reasons']}."
        )
    if benchmark:
        static = [e for e in benchmark["episodes"] if "-" not in e["env"]]
        base, safer = pooled(static, key_of_base), pooled(static, "safernav")
        if base["trials"]:
            lines.append(
                f"- G3 (OOD boxes, all static TE/CY trials pooled): {label} goal rate {100 * base['goal_rate']:.0f} %, "
                f"{base['collisions_per_run']:.2f} collisions per run over {base['trials']} runs."
            )
        if base["trials"] and safer["trials"]:
            verdicts["g4"], sentence = g4_verdict(safer, base, label)
            lines.append(f"- G4: {sentence}")
            ablations = [e for e in (ablation or {}).get("episodes", []) if "-" not in e["env"]]
            for method, variant in (
                ("safernav", "full model"),
                ("safernav-direct", "direct path only"),
                ("safernav-seg", "seg-only branch only"),
            ):
                p = pooled(ablations, method)
                if p["trials"]:
                    lines.append(
                        f"  - ablation (RoboMaster, TE + CY), {variant}: goal rate {100 * p['goal_rate']:.0f} %, "
                        f"{p['collisions_per_run']:.2f} collisions per run over {p['trials']} runs."
                    )
    if held_out:
        verdict, line = g4_random_line(held_out, key_of_base, label)
        if verdict is not None:
            verdicts["g4_random"] = verdict
            lines.append(line)
    if gates and gates.get("learning_curve"):
        lines += [
            "",
            f"{label}'s goal rate in the obstacle-free TE/CY (privileged localization) against the (context, goal) "
            "pairs it trained on:",
            "",
            "| step | pairs | goals | goal rate | collisions/run |",
            "|---|---|---|---|---|",
        ]
        for point in gates["learning_curve"]:
            lines.append(
                f"| {point['step']} | {point.get('pairs', point.get('samples'))} | {point['successes']}/{point['trials']} | "
                f"{100 * point['goal_rate']:.0f} % | {point['collisions_per_run']:.2f} |"
            )
    return lines, verdicts


def save_training_curves(path: Path, logs: dict[str, list[dict]]) -> None:
    """Loss terms vs step for every training run, one panel per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [(name, rows) for name, rows in logs.items() if rows]
    if not runs:
        return
    fig, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs), 3.4), squeeze=False)
    for ax, (name, rows) in zip(axes[0], runs):
        steps = [r["step"] for r in rows]
        for key in ("loss", "loss_dist", "loss_action", "loss_diffusion", "loss_safe", "loss_dir"):
            if all(key in r for r in rows):
                values = [r[key] for r in rows]
                ax.plot(
                    steps,
                    values,
                    label=key + (" (/100)" if key == "loss_dist" else ""),
                    **({"ls": "--"} if key == "loss" else {}),
                )
                if key == "loss_dist":
                    ax.lines[-1].set_ydata(np.asarray(values) / 100)
        ax.set_yscale("log")
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("step")
        ax.grid(True, linestyle=":")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("loss (log scale)")
    fig.suptitle("Training losses from lerobot-train's logs", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def settings_line(settings: tuple[tuple[str, object], ...]) -> str:
    """The sentence naming SAFER-Nav's settings that differ from its config's (the paper's) defaults."""
    if not settings:
        return "SAFER-Nav runs with its config's defaults (the paper's values)."
    named = ", ".join(f"`{key}={value}`" for key, value in settings)
    return (
        f"SAFER-Nav (every `safernav` stage, the ablations included) runs with {named} instead of its config's "
        "defaults (the paper's values); `StudyScale.safernav_settings` says why."
    )


def write_report(study, stages: list[str]) -> dict:
    """Write the report of ``study`` (a ``sim.study.Study``) from the outputs of its ``stages``."""
    out, work = study.out, study.work
    # the markers name the run's folders and checkpoints: recorded relative to the repository
    markers = {stage: relative_paths(_load(study.marker(stage))) for stage in stages}
    gates = _load(out / "gates" / "gates.json")
    benchmark = _load(out / "benchmark" / "results.json")
    ablation = _load(out / "ablation" / "results.json")
    held_out = _load(out / "random" / "results.json")
    logs = {
        stage: read_training_log(study.stage_dir(stage) / "train.log")
        for stage in ("backbone", "nomad", "safernav", "safernav_direct", "safernav_seg")
        if (study.stage_dir(stage) / "train.log").is_file()
    }
    save_training_curves(out / "training_curves.png", logs)
    command = " ".join(
        [
            "safernav-sim",
            "study",
            "--scale",
            study.scale.name,
            "--out",
            report_path(out),
            "--work",
            report_path(work),
        ]
        + (
            ["--backbone-checkpoint", report_path(study.backbone_checkpoint)]
            if study.backbone_checkpoint
            else []
        )
    )
    header = [
        f"# Simulator study ({'pipeline check at toy scale: these numbers are not results' if study.scale.name == 'demo' else 'full scale'})",
        "",
        f"Produced by `{command}` at commit `{commit_hash()}` on {time.strftime('%Y-%m-%d')} "
        f"({platform.machine()}, {study.threads} torch threads, Python {sys.version.split()[0]}). Nothing here is edited by hand.",
        "",
        settings_line(study.scale.safernav_settings),
        "",
        "## Where the time went",
        "",
        "| stage | minutes | what |",
        "|---|---|---|",
    ]
    for stage, marker in markers.items():
        if marker:
            what = ", ".join(
                f"{k}={v}"
                for k, v in marker.items()
                if k not in ("stage", "seconds", "root", "checkpoint") and not isinstance(v, dict | list)
            )
            header.append(f"| {stage} | {marker['seconds'] / 60:.1f} | {what} |")
    total = sum(m["seconds"] for m in markers.values() if m)
    header += [f"| total | {total / 60:.1f} | |", ""]
    not_run = [stage for stage, marker in markers.items() if not marker]
    if not_run:
        header += [f"Not run (no done-marker): {', '.join(not_run)}; their tables are absent below.", ""]
    # every table says which CNN the learned methods' encoders are (all alike within one study)
    encoders = f"encoders: {study.scale.image_encoder}"
    from lerobot_safernav.policies.registry import policy_spec

    baseline = policy_spec(study.scale.backbone).roles[0].methods[0]
    encoders = f"{encoders}; baseline and SAFER-Nav's frozen backbone: {baseline.label}"
    nomad_g1 = (markers.get("nomad") or {}).get("g1_privileged")
    lines, verdicts = gate_lines(
        gates,
        benchmark,
        ablation,
        encoders,
        (baseline.key, baseline.label),
        nomad_g1=nomad_g1,
        held_out=held_out,
    )
    parts = ["\n".join(header), "\n".join(lines)]
    for name, title, where in (
        ("benchmark", "Benchmark", "TE, CY, dynamic; "),
        ("ablation", "Ablation", "RoboMaster, TE and CY; "),
        ("random", "Randomized held-out corridors with OOD boxes", ""),
    ):
        if (out / name / "tables.md").is_file():
            parts.append(f"## {title} ({where}{encoders})\n\n" + (out / name / "tables.md").read_text())
    parts.append(
        "Plots: `benchmark/scatter.png` (goal rate vs collisions per run), `benchmark/trajectories/` (per-trial paths), "
        "`training_curves.png` (loss terms vs step), `gates/` (the gates' tables)."
    )
    (out / "tables.md").write_text("\n\n".join(parts) + "\n")
    payload = {
        "command": command,
        "commit": commit_hash(),
        "scale": study.scale.__dict__,
        "stages": markers,
        "gates": gates,
        "verdicts": verdicts,
        "training": {k: v[-1] if v else None for k, v in logs.items()},
        "benchmark": {k: benchmark[k] for k in ("static", "dynamic", "settings", "wall_time_s")}
        if benchmark
        else None,
        "random": {k: held_out[k] for k in ("static", "settings", "wall_time_s")} if held_out else None,
    }
    (out / "results.json").write_text(json.dumps(payload, indent=1, default=str))
    return {"verdicts": verdicts, "minutes": round(total / 60, 1)}


def read_training_log(path: Path) -> list[dict]:
    """LeRobot's periodic log lines (``step:25 ... loss:0.12 ...``) as dicts of floats, with the step
    counted from the ``# start step`` / ``# log_freq`` lines the study writes before each run (a
    resumed run repeats the steps after its checkpoint; the later values win)."""
    rows: dict[int, dict] = {}
    step, log_freq = 0, 1
    for line in path.read_text(errors="replace").splitlines():
        if line.startswith("# start step "):
            step = int(line.split()[-1])
        elif line.startswith("# log_freq "):
            log_freq = int(line.split()[-1])
        elif (match := re.search(r" step:\S+ smpl:\S+ .*? (loss:.*)$", line)) is not None:
            step += log_freq
            rows[step] = {
                "step": step,
                **{k: float(v) for k, v in re.findall(r"(\w+):(-?[0-9.]+(?:e-?\d+)?)", match.group(1))},
            }
    return [rows[k] for k in sorted(rows)]
