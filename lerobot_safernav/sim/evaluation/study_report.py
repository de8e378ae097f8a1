"""The study's report: ``tables.md``, ``results.json`` and ``training_curves.png`` in the study's ``--out``.

Every number comes from the files the earlier stages wrote (benchmark ``results.json``, the gates,
LeRobot's training logs, the stage markers); nothing is typed in by hand.

The baseline is the study's backbone policy (ViNT in the paper; GNM at the full scale, the one that
learns to drive when trained from scratch on a CPU), named in every line. The gates:

* G1: the trained baseline reaches >= 90 % of goals in obstacle-free TE and CY with privileged localization;
* G2: >= 80 % with its own topomap localization; G1 and G2 also ask for at most 0.1 wall contacts per run,
  and each is judged on every robot apart (``by_robot`` of the gates record): it passes only where every
  robot passes (a record without ``by_robot`` is judged pooled);
* G3: with out-of-distribution boxes, the baseline's goal rate and collisions per run;
* G4: SAFER-Nav reaches the goal at least as often as the baseline with <= 1/3 of its collisions per
  run, reported with both methods' route progress. SAFER-Nav's numbers are the mean over its training
  seeds (``StudyScale.safernav_seeds``; each seed ran the baseline's trials), the collisions ratio with
  a two-level bootstrap interval (seeds, then paired trials within each). It is "not meaningful" while the baseline reaches
  no goal: against one that never arrives, fewer collisions can just mean that the robot did not move.
  It is judged on the pooled static TE/CY runs of the primary benchmark (the paper's setting: each
  method's own topomap localization at the full scale), again on the privileged second run where it
  ran (``g4_privileged``) and, where the
  ``random`` stage ran, again on its randomized held-out corridors (``g4_random``), with the paired
  bootstrap interval of the collisions ratio: where the baseline reaches no TE/CY goal, those corridors
  are where G4 means something.

Each gate's verdict is ``"passed"``, ``"not reached"`` or ``"not meaningful"``.

The camera-only setting (stages ``segmenter`` and ``depth``) has its own section: each method with a
camera-only row beside its privileged-perception one (SAFER-Nav on the simulator's exact masks and on
the distilled segmenter's, its seed mean; CARE on the exact depth and on the distilled network's), per
benchmark run and setting.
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
from lerobot_safernav.sim.evaluation.methods import METHODS, ROBOT_LABELS
from lerobot_safernav.sim.evaluation.stats import (
    seed_mean_interval,
    seed_mean_ratio_interval,
)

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
        return {
            "trials": 0,
            "goal_rate": None,
            "collisions_per_run": None,
            "progress_m": None,
            "wall_contacts_per_run": None,
        }
    return {
        "trials": len(chosen),
        "goal_rate": float(np.mean([e["success"] for e in chosen])),
        "collisions_per_run": float(np.mean([e["collisions"] for e in chosen])),
        "progress_m": float(np.mean([e["progress"] for e in chosen])),
        # None for episodes recorded before wall contacts were counted apart from collisions
        "wall_contacts_per_run": float(np.mean([e["wall_contacts"] for e in chosen]))
        if all("wall_contacts" in e for e in chosen)
        else None,
    }


def load_over_seeds(folder: Path, seeds: tuple[int, ...]) -> dict | None:
    """A benchmark's ``results.json`` in ``folder`` (every method, SAFER-Nav at training seed ``seeds[0]``)
    with ``safernav_seeds``: training seed -> SAFER-Nav's episodes, those of the further seeds read from
    ``folder/seed<N>/results.json`` (the same trials), and ``segmenter_seeds`` alike for its camera-only
    row where it ran; seeds not run yet are left out."""
    results = _load(folder / "results.json")
    if results is None:
        return None
    further = {seed: _load(folder / f"seed{seed}" / "results.json") for seed in seeds[1:]}
    # SAFER-Nav's rows run at every seed: on the exact masks, and on the segmenter's (camera-only)
    for method, key in (("safernav", "safernav_seeds"), ("safernav-segmenter", "segmenter_seeds")):
        by_seed = {seeds[0]: [e for e in results["episodes"] if e["method"] == method]}
        for seed, more in further.items():
            if more is not None:
                by_seed[seed] = [e for e in more["episodes"] if e["method"] == method]
        if by_seed[seeds[0]]:
            results[key] = {seed: runs for seed, runs in by_seed.items() if runs}
    return results


def safernav_by_seed(results: dict) -> dict:
    """Training seed -> SAFER-Nav's episodes of a benchmark's results (:func:`load_over_seeds`); one
    unnamed seed (None) for results without ``safernav_seeds``."""
    if results.get("safernav_seeds"):
        return results["safernav_seeds"]
    runs = [e for e in results["episodes"] if e["method"] == "safernav"]
    return {None: runs} if runs else {}


def seeds_phrase(seeds) -> str:
    """ "3 seeds: 1000, 1001, 1002", "1 seed: 1000" ("1 seed" where the seed is not known)."""
    named = [str(seed) for seed in seeds if seed is not None]
    count = f"{len(list(seeds))} seed{'s' if len(list(seeds)) > 1 else ''}"
    return f"{count}: {', '.join(named)}" if named else count


def _trial_key(episode: dict) -> tuple:
    return (episode.get("robot"), episode["env"], episode.get("trial"))


def over_seeds(
    by_seed: dict, baseline_runs: list[dict], keep=lambda e: True, method: str = "safernav"
) -> dict:
    """SAFER-Nav's (row ``method``'s) seed mean on the episodes ``keep`` selects: per seed its pooled numbers
    (:func:`pooled`), their mean over seeds, the two-level intervals of goal rate, collisions and wall
    contacts per run (:func:`seed_mean_interval`), and the collisions ratio with the baseline's same
    trials and its interval (:func:`seed_mean_ratio_interval`, None where the baseline has none)."""
    runs = {seed: [e for e in episodes if keep(e)] for seed, episodes in by_seed.items()}
    runs = {seed: episodes for seed, episodes in runs.items() if episodes}
    if not runs:
        return {}
    per_seed = {seed: pooled(episodes, method) for seed, episodes in runs.items()}
    mean = {
        key: float(np.mean([p[key] for p in per_seed.values()]))
        if all(p[key] is not None for p in per_seed.values())
        else None
        for key in ("goal_rate", "collisions_per_run", "progress_m", "wall_contacts_per_run")
    }
    result = {
        **mean,
        "trials": max(p["trials"] for p in per_seed.values()),
        "seeds": list(runs),
        "per_seed": per_seed,
        "goal_rate_ci95": seed_mean_interval([[float(e["success"]) for e in r] for r in runs.values()]),
        "collisions_per_run_ci95": seed_mean_interval([[e["collisions"] for e in r] for r in runs.values()]),
        "wall_contacts_per_run_ci95": seed_mean_interval(
            [[e["wall_contacts"] for e in r] for r in runs.values()]
        )
        if mean["wall_contacts_per_run"] is not None
        else None,
        "ratio": None,
    }
    base = {_trial_key(e): e["collisions"] for e in baseline_runs if keep(e)}
    shared = sorted(set(base).intersection(*({_trial_key(e) for e in r} for r in runs.values())), key=str)
    base_values = [float(base[k]) for k in shared]
    if shared and sum(base_values) > 0:
        values = [
            [float({_trial_key(e): e["collisions"] for e in r}[k]) for k in shared] for r in runs.values()
        ]
        result["ratio"] = float(np.mean([np.mean(v) for v in values]) / np.mean(base_values))
        result["ratio_ci95"] = seed_mean_ratio_interval(values, base_values)
        result["paired_trials"] = len(shared)
    return result


def ratio_sentence(seeds: dict, label: str, what: str = "paired trials") -> str:
    """The collisions ratio of :func:`over_seeds` in words, with its interval against G4's 1/3."""
    low, high = seeds["ratio_ci95"]
    n = len(seeds["seeds"])
    return (
        f"Collisions per run {seeds['ratio']:.2f} of {label}'s, 95 % two-level bootstrap [{low:.2f}, {high:.2f}] "
        f"over {n} seed{'s' if n > 1 else ''} and {seeds['paired_trials']} {what}"
        f"{'' if high <= G4_COLLISION_RATIO else ' (the interval reaches above 1/3)'}."
    )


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


def robot_gate_verdicts(gate: dict, min_goal_rate: float) -> tuple[str, str]:
    """G1/G2's verdict on every robot of ``gate``'s ``by_robot`` (each by :func:`gate_verdict`; passed only
    where every robot passes) and the sentence of each robot's goals and wall contacts; the pooled
    verdict and no sentence for a gates record without ``by_robot``."""
    by_robot = gate.get("by_robot")
    if not by_robot:
        return gate_verdict(gate, min_goal_rate)[0], ""
    parts, verdicts = [], []
    for robot, g in by_robot.items():
        verdict, clause = gate_verdict(g, min_goal_rate)
        verdicts.append(verdict)
        parts.append(
            f"{ROBOT_LABELS.get(robot, robot)} {g['successes']}/{g['trials']} goals ({100 * g['goal_rate']:.0f} %)"
            f"{clause}: {verdict}"
        )
    return (PASSED if all(v == PASSED for v in verdicts) else NOT_REACHED), "; ".join(parts)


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
    base = pooled(episodes, key_of_base)
    seeds = over_seeds(safernav_by_seed(held_out), [e for e in episodes if e["method"] == key_of_base])
    if not (base["trials"] and seeds):
        return None, None
    verdict, sentence = g4_verdict(seeds, base, label)
    sentence += f" SAFER-Nav: mean of {seeds_phrase(seeds['seeds'])}."
    if seeds["ratio"] is not None:
        sentence += " " + ratio_sentence(seeds, label, "shared corridors")
    return verdict, f"- G4 on the {base['trials']} randomized held-out corridors with OOD boxes: {sentence}"


def g4_static_lines(results: dict, key_of_base: str, label: str, name: str) -> tuple[str | None, list[str]]:
    """(verdict, lines) of G4 on a benchmark's pooled static TE/CY runs, SAFER-Nav's seed mean against the
    baseline; ``name`` heads the line ("G4", "G4 in the second table ...")."""
    static = [e for e in results["episodes"] if "-" not in e["env"]]
    base = pooled(static, key_of_base)
    seeds = over_seeds(
        safernav_by_seed(results),
        [e for e in static if e["method"] == key_of_base],
        lambda e: "-" not in e["env"],
    )
    if not (base["trials"] and seeds):
        return None, []
    verdict, sentence = g4_verdict(seeds, base, label)
    lines = [f"- {name}: {sentence}"]
    detail = f"  - SAFER-Nav: mean of {seeds_phrase(seeds['seeds'])}."
    if seeds["ratio"] is not None:
        detail += " " + ratio_sentence(seeds, label)
    lines.append(detail)
    return verdict, lines


def gate_lines(
    gates: dict | None,
    benchmark: dict | None,
    ablation: dict | None = None,
    encoders: str | None = None,
    baseline: tuple[str, str] = ("vint", "ViNT"),
    nomad_g1: dict | None = None,
    held_out: dict | None = None,
    privileged: dict | None = None,
) -> tuple[list[str], dict]:
    """The gates section; ``encoders`` (e.g. "encoders: efficientnet-b0") goes into its heading,
    ``baseline`` is the backbone policy's (method key, label), ``nomad_g1`` the goal-rate summary of
    stage ``nomad``'s NoMaD in G1's trials (not a gate: G1 and G2 are the baseline's), ``held_out``
    the ``random`` stage's results (G4 again on its corridors), ``privileged`` the second benchmark run's
    (privileged localization; G4 again). SAFER-Nav's numbers are its seed mean (:func:`over_seeds`)."""
    key_of_base, label = baseline
    lines, verdicts = [f"## Gates ({encoders})" if encoders else "## Gates", ""], {}
    if gates:
        for key, threshold, name in (
            ("g1_privileged", G1_MIN, "G1 (privileged localization, obstacle-free TE/CY)"),
            ("g2_topomap", G2_MIN, f"G2 ({label}'s topomap localization, obstacle-free TE/CY)"),
        ):
            g = gates[key]
            _, walls = gate_verdict(g, threshold)
            verdicts[key], by_robot = robot_gate_verdicts(g, threshold)
            needs = f"needs {100 * threshold:.0f} %" + (" on every robot" if by_robot else "")
            lines.append(
                f"- {name}: {label} reached {g['successes']}/{g['trials']} goals ({100 * g['goal_rate']:.0f} %; "
                f"{needs}){walls}: **{verdicts[key]}**. End reasons: {g['end_reasons']}."
            )
            if by_robot:
                lines.append(f"  - by robot: {by_robot}.")
    if nomad_g1:
        lines.append(
            f"- NoMaD (stage nomad, trained as {label} is) in G1's trials: {nomad_g1['successes']}/"
            f"{nomad_g1['trials']} goals ({100 * nomad_g1['goal_rate']:.0f} %). End reasons: {nomad_g1['end_reasons']}."
        )
        if nomad_g1.get("by_robot"):
            lines.append(
                "  - by robot: "
                + "; ".join(
                    f"{ROBOT_LABELS.get(robot, robot)} {g['successes']}/{g['trials']} goals, "
                    f"{g['wall_contacts_per_run']:.2f} wall contacts per run"
                    for robot, g in nomad_g1["by_robot"].items()
                )
                + "."
            )
    if benchmark:
        static = [e for e in benchmark["episodes"] if "-" not in e["env"]]
        base = pooled(static, key_of_base)
        if base["trials"]:
            walls = base["wall_contacts_per_run"]
            lines.append(
                f"- G3 (OOD boxes, all static TE/CY trials pooled): {label} goal rate {100 * base['goal_rate']:.0f} %, "
                f"{base['collisions_per_run']:.2f} collisions per run"
                + ("" if walls is None else f" and {walls:.2f} wall contacts per run")
                + f" over {base['trials']} runs."
            )
        verdict, g4 = g4_static_lines(benchmark, key_of_base, label, "G4")
        if verdict is not None:
            verdicts["g4"] = verdict
            lines += g4
            ablations = [e for e in (ablation or {}).get("episodes", []) if "-" not in e["env"]]
            trained = seeds_phrase((ablation or {}).get("seeds", [None]))
            for method, variant in (
                ("safernav", "full model"),
                ("safernav-direct", "direct path only"),
                ("safernav-seg", "seg-only branch only"),
            ):
                p = pooled(ablations, method)
                if p["trials"]:
                    lines.append(
                        f"  - ablation (RoboMaster, TE + CY), {variant}: goal rate {100 * p['goal_rate']:.0f} %, "
                        f"{p['collisions_per_run']:.2f} collisions per run over {p['trials']} runs ({trained})."
                    )
    if privileged:
        verdict, g4 = g4_static_lines(
            privileged, key_of_base, label, "G4 in the second table (privileged localization)"
        )
        if verdict is not None:
            verdicts["g4_privileged"] = verdict
            lines += g4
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
    seeds = study.scale.safernav_seeds
    benchmark = load_over_seeds(out / "benchmark", seeds)
    privileged = load_over_seeds(out / "benchmark_privileged", seeds)
    ablation = load_ablations(out / "ablation", study.scale.seeds_of_ablations)
    held_out = load_over_seeds(out / "random", seeds)
    logs = {}
    for stage in ("backbone", "nomad", "safernav", "safernav_direct", "safernav_seg"):
        if (study.stage_dir(stage) / "train.log").is_file():
            logs[stage] = read_training_log(study.stage_dir(stage) / "train.log")
        for seed in study.training_seeds(stage) if stage.startswith("safernav") else ():
            if (study.stage_dir(stage) / f"seed{seed}" / "train.log").is_file():
                logs[f"{stage} seed {seed}"] = read_training_log(
                    study.stage_dir(stage) / f"seed{seed}" / "train.log"
                )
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
        privileged=privileged,
    )
    parts = ["\n".join(header), "\n".join(lines)]
    runs = [("benchmark", benchmark), ("benchmark_privileged", privileged), ("random", held_out)]
    seed_section = seed_table(
        [(f"{name} ({_localization_name(results)})", results) for name, results in runs if results],
        (baseline.key, baseline.label),
    )
    if seed_section:
        parts.append(f"## SAFER-Nav over its training seeds ({encoders})\n\n" + "\n".join(seed_section))
    camera_section, camera_records = camera_only_table(
        [(f"{name} ({_localization_name(results)})", results) for name, results in runs[:2] if results],
        baseline.key,
    )
    if camera_section:
        parts.append(
            f"## Camera-only setting ({encoders})\n\n{camera_only_intro(markers)}\n\n"
            + "\n".join(camera_section)
        )
    order = [("benchmark", "Benchmark", "TE, CY, dynamic; ", benchmark)]
    if privileged is not None:
        order[0] = ("benchmark", "Benchmark, primary", "TE, CY, dynamic; ", benchmark)
        order.append(("benchmark_privileged", "Benchmark, second table", "TE, CY, dynamic; ", privileged))
    order += [
        ("ablation", "Ablation", "RoboMaster, TE and CY; ", None),
        ("random", "Randomized held-out corridors with OOD boxes", "", held_out),
    ]
    for name, title, where, results in order:
        if (out / name / "tables.md").is_file():
            if results is not None:
                title = f"{title}: {_localization_name(results)}"
            note = _seed_note(results, ablation if name == "ablation" else None)
            parts.append(f"## {title} ({where}{encoders})\n\n{note}" + (out / name / "tables.md").read_text())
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
        "benchmark_privileged": {k: privileged[k] for k in ("static", "dynamic", "settings", "wall_time_s")}
        if privileged
        else None,
        "safernav_seeds": {
            name: _seed_summary(results, baseline.key)
            for name, results in (
                ("benchmark", benchmark),
                ("benchmark_privileged", privileged),
                ("random", held_out),
            )
            if results
        },
        "random": {k: held_out[k] for k in ("static", "settings", "wall_time_s")} if held_out else None,
        "camera_only": camera_records,
    }
    (out / "results.json").write_text(json.dumps(payload, indent=1, default=str))
    return {"verdicts": verdicts, "minutes": round(total / 60, 1)}


def load_ablations(folder: Path, seeds: tuple[int, ...]) -> dict | None:
    """The ablation stage's ``results.json`` (its first seed) with the episodes of its further seeds
    (``folder/seed<N>``) added and ``seeds``: the training seeds read."""
    results = _load(folder / "results.json")
    if results is None:
        return None
    read = [seeds[0]]
    for seed in seeds[1:]:
        more = _load(folder / f"seed{seed}" / "results.json")
        if more is not None:
            results["episodes"] = results["episodes"] + more["episodes"]
            read.append(seed)
    return {**results, "seeds": read}


def _localization_name(results: dict | None) -> str:
    localization = ((results or {}).get("settings") or {}).get("localization")
    return {"policy": "topomap localization", "privileged": "privileged localization"}.get(localization, "")


def _seed_note(results: dict | None, ablation: dict | None) -> str:
    """The line under a benchmark table's heading naming the SAFER-Nav seed in its rows."""
    if ablation is not None:
        first = ablation["seeds"][0]
        return (
            f"SAFER-Nav and its ablations at training seed {first} (the gates' ablation lines pool "
            f"{seeds_phrase(ablation['seeds'])}).\n\n"
        )
    seeds = list(safernav_by_seed(results)) if results else []
    if not seeds or seeds == [None]:
        return ""
    if len(seeds) == 1:
        return f"SAFER-Nav at training seed {seeds[0]} (1 seed).\n\n"
    return (
        f"SAFER-Nav's rows: training seed {seeds[0]}; the mean over its {seeds_phrase(seeds)} is in "
        '"SAFER-Nav over its training seeds".\n\n'
    )


def _settings_of(results: dict) -> list[tuple[str, object]]:
    """(name, episode filter) of a benchmark's settings: static runs pooled, then each dynamic scenario."""
    envs = list(dict.fromkeys(e["env"] for e in results["episodes"]))
    static = [env for env in envs if "-" not in env]
    settings = [("/".join(static), lambda e: "-" not in e["env"])] if static else []
    return settings + [(env, lambda e, env=env: e["env"] == env) for env in envs if "-" in env]


def _interval(value: float | None, ci, scale: float = 1.0, digits: int = 2) -> str:
    if value is None:
        return "N/A"
    low, high = ci
    return f"{scale * value:.{digits}f} [{scale * low:.{digits}f}, {scale * high:.{digits}f}]"


def seed_table(runs: list[tuple[str, dict]], baseline: tuple[str, str]) -> list[str]:
    """The section of SAFER-Nav's seed means: one row per benchmark run (``runs``: (name, results)) and
    setting (static TE/CY pooled, each dynamic scenario), the baseline's numbers on the same trials, and a
    line per row with each seed's own numbers; empty without SAFER-Nav runs."""
    key_of_base, label = baseline
    rows, details, all_seeds = [], [], set()
    for name, results in runs:
        by_seed = safernav_by_seed(results)
        if not by_seed:
            continue
        base_runs = [e for e in results["episodes"] if e["method"] == key_of_base]
        for setting, keep in _settings_of(results):
            seeds = over_seeds(by_seed, base_runs, keep)
            if not seeds:
                continue
            all_seeds.update(seeds["seeds"])
            base = pooled([e for e in base_runs if keep(e)], key_of_base)
            ratio = _interval(seeds["ratio"], seeds["ratio_ci95"]) if seeds["ratio"] is not None else "N/A"
            base_cells = (
                f"{100 * base['goal_rate']:.0f} %, {base['collisions_per_run']:.2f}, "
                f"{'N/A' if base['wall_contacts_per_run'] is None else format(base['wall_contacts_per_run'], '.2f')}"
                if base["trials"]
                else "not run"
            )
            rows.append(
                f"| {name}: {setting} | {seeds_phrase(seeds['seeds'])} | {seeds['trials']} | "
                f"{_interval(seeds['goal_rate'], seeds['goal_rate_ci95'], 100, 0)} % | "
                f"{_interval(seeds['collisions_per_run'], seeds['collisions_per_run_ci95'])} | "
                f"{_interval(seeds['wall_contacts_per_run'], seeds['wall_contacts_per_run_ci95'] or (0, 0))} | "
                f"{ratio} | {base_cells} |"
            )
            own = "; ".join(
                f"seed {seed}: {round(p['goal_rate'] * p['trials'])}/{p['trials']} goals, "
                f"{p['collisions_per_run']:.2f} collisions"
                + (
                    ""
                    if p["wall_contacts_per_run"] is None
                    else f", {p['wall_contacts_per_run']:.2f} wall contacts"
                )
                + " per run"
                for seed, p in seeds["per_seed"].items()
            )
            details.append(f"- {name}: {setting}, each seed: {own}.")
    if not rows:
        return []
    return [
        "SAFER-Nav's seed mean of per-run numbers, each seed on the baseline's trials, with 95 % intervals from a "
        "two-level bootstrap (seeds, then trials within each; the collisions ratio over the same trials of "
        f"{label}, run once). Collisions are with obstacles; wall contacts are counted apart.",
        "",
        f"| run: setting | SAFER-Nav seeds | runs per seed | goal rate [95 %] | collisions/run [95 %] | "
        f"wall contacts/run [95 %] | collisions vs {label} [95 %] | {label}: goal rate, collisions/run, wall contacts/run |",
        "|---|---|---:|---:|---:|---:|---:|---|",
        *rows,
        "",
        *details,
    ]


def camera_pairs(key_of_base: str) -> tuple[tuple[str, str], ...]:
    """(privileged-perception row, its camera-only row) of every method the study runs in both settings."""
    return (
        ("safernav", "safernav-segmenter"),
        (f"{key_of_base}+care", f"{key_of_base}+care-camera"),
        ("nomad+care", "nomad+care-camera"),
    )


def _setting_numbers(results: dict, method: str, keep) -> dict:
    """Goal rate, collisions and wall contacts per run of ``method``'s runs that ``keep`` selects: SAFER-Nav's
    two rows as their seed mean (:func:`over_seeds`), another method pooled; empty without such runs."""
    by_seed = {"safernav": safernav_by_seed(results), "safernav-segmenter": results.get("segmenter_seeds")}
    if method in by_seed:
        seeded = by_seed[method] or {None: [e for e in results["episodes"] if e["method"] == method]}
        return over_seeds(seeded, [], keep, method=method)
    numbers = pooled([e for e in results["episodes"] if keep(e)], method)
    return numbers if numbers["trials"] else {}


def camera_only_table(runs: list[tuple[str, dict]], key_of_base: str) -> tuple[list[str], list[dict]]:
    """The camera-only section's table: per benchmark run (``runs``: (name, results)), setting (static TE/CY
    pooled, each dynamic scenario) and method of :func:`camera_pairs` that ran in both settings, its
    numbers with privileged perception and camera-only and their difference; and the same as records.
    Empty without a camera-only row."""

    def cells(n: dict) -> str:
        walls = n["wall_contacts_per_run"]
        return (
            f"{100 * n['goal_rate']:.0f} %, {n['collisions_per_run']:.2f}, "
            f"{'N/A' if walls is None else format(walls, '.2f')}"
        )

    rows, records = [], []
    for name, results in runs:
        for setting, keep in _settings_of(results):
            for exact, camera in camera_pairs(key_of_base):
                privileged, camera_only = (_setting_numbers(results, m, keep) for m in (exact, camera))
                if not (privileged and camera_only):
                    continue
                seeds = camera_only.get("seeds")
                label = METHODS[exact].label + (f" ({seeds_phrase(seeds)})" if seeds else "")
                rows.append(
                    f"| {name}: {setting} | {label} | {camera_only['trials']} | {cells(privileged)} | "
                    f"{cells(camera_only)} | {100 * (camera_only['goal_rate'] - privileged['goal_rate']):+.0f} pp, "
                    f"{camera_only['collisions_per_run'] - privileged['collisions_per_run']:+.2f} |"
                )
                records.append(
                    {
                        "run": name,
                        "setting": setting,
                        "method": exact,
                        "camera_only_method": camera,
                        **{
                            f"{which}_{key}": numbers[key]
                            for which, numbers in (("privileged", privileged), ("camera_only", camera_only))
                            for key in ("trials", "goal_rate", "collisions_per_run", "wall_contacts_per_run")
                        },
                    }
                )
    if not rows:
        return [], []
    return [
        "| run: setting | method | runs (per seed) | privileged perception: goal rate, collisions/run, "
        "wall contacts/run | camera-only: goal rate, collisions/run, wall contacts/run | camera-only minus "
        "privileged: goal rate, collisions/run |",
        "|---|---|---:|---|---|---|",
        *rows,
    ], records


def camera_only_intro(markers: dict) -> str:
    """The camera-only section's first sentence: what each setting gives each method, with the distilled
    networks' budgets and held-out numbers from the ``segmenter`` and ``depth`` stages' markers."""
    segmenter, depth = markers.get("segmenter") or {}, markers.get("depth") or {}

    def number(value, digits: int = 3) -> str:
        return "N/A" if value is None else f"{value:.{digits}f}"

    return (
        "Privileged perception: SAFER-Nav reads the simulator's exact traversability masks and CARE its exact "
        "depth; camera-only: SAFER-Nav reads the masks of the floor segmenter distilled in stage `segmenter` "
        f"(held-out IoU {number(segmenter.get('held_out_iou'))} against the exact masks) and CARE the depth of "
        "the monocular network distilled in stage `depth` (held-out AbsRel "
        f"{number(depth.get('held_out_abs_rel_care_range'))} within CARE's range), each on `data_boxes` at "
        f"{segmenter.get('steps', 'N/A')} steps x batch {segmenter.get('batch_size', 'N/A')}. The policies and "
        "trials are the same in both; SAFER-Nav's numbers are its seed mean."
    )


def _seed_summary(results: dict, key_of_base: str) -> dict:
    """results.json's record of SAFER-Nav's seed mean on a benchmark's static runs."""
    static = [e for e in results["episodes"] if "-" not in e["env"] and e["method"] == key_of_base]
    seeds = over_seeds(safernav_by_seed(results), static, lambda e: "-" not in e["env"])
    return {k: v for k, v in seeds.items() if k != "per_seed"} | {
        "per_seed": {str(seed): p for seed, p in seeds.get("per_seed", {}).items()}
    }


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
