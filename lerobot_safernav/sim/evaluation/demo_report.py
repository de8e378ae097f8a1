"""The demo's report (``safernav-sim demo``): ``report.md`` in the demo's ``--out``, with the trajectory
pictures embedded and the MP4 linked. :func:`write_demo_report` writes it from plain numbers;
:func:`report_from_outputs` gathers them from a finished demo's stage outputs."""

from __future__ import annotations

import json
import time
from pathlib import Path

REPORT_FILE = "report.md"
STUDY_STEPS = 1200  # the full study's fine-tune (StudyScale "full"), for the report's comparison
STUDY_BOX_RUNS = 240


def _rate(aggregate: dict) -> str:
    return (
        f"{aggregate['successes']}/{aggregate['trials']} goals, "
        f"{aggregate['collisions_per_run']:.2f} collisions per run"
    )


def write_demo_report(
    path: Path,
    *,
    command: str,
    backbone: str,
    backbone_label: str,
    drives: dict[str, dict[str, dict]],
    finetune: dict,
    comparison: dict[str, dict],
    drive_pictures: list[tuple[str, str]],
    comparison_pictures: list[tuple[str, str]],
    video: dict | None,
    stages: dict[str, float],
) -> str:
    """Write the demo's Markdown report to ``path`` and return it.

    ``drives``: localization (its description) -> env ("TE", "CY") -> the backbone's aggregate
    (``successes``, ``trials``, ``collisions_per_run``); ``finetune``: ``steps``, ``pairs``,
    ``episodes``, ``frames``, ``seconds`` and ``loss`` (the last logged loss terms, or None);
    ``comparison``: method label -> its aggregate on the box corridors (the same corridors for each);
    ``*_pictures``: (caption, path relative to ``path``'s folder), each of which must exist;
    ``video``: ``path`` (relative), ``frames``, ``fps``, ``caption``; ``stages``: stage -> seconds.
    """
    folder = path.parent
    named = [p for _, p in drive_pictures + comparison_pictures] + ([video["path"]] if video else [])
    missing = [p for p in named if not (folder / p).is_file()]
    if missing:
        raise FileNotFoundError(f"demo report {path}: the files it names do not exist: {missing}")
    corridors = {a["trials"] for a in comparison.values()}
    if len(corridors) > 1:
        raise ValueError(f"demo report: the methods ran different numbers of corridors {sorted(corridors)}")
    count = corridors.pop() if corridors else 0
    total = sum(stages.values())
    lines = [
        "# SAFER-Nav demo: a policy driving in the simulator",
        "",
        f"Produced by `{command}` on {time.strftime('%Y-%m-%d')} in {total / 60:.1f} min. "
        "Every number below was measured in this run.",
        "",
        f"## 1. The committed backbone drives: {backbone_label} in the obstacle-free TE and CY",
        "",
        f"`{backbone}`, steering to predicted waypoint 1, RoboMaster, randomized start poses:",
        "",
        "| localization | TE | CY |",
        "|---|---|---|",
    ]
    for localization, envs in drives.items():
        lines.append(
            f"| {localization} | {_rate(envs['TE']) if 'TE' in envs else '-'} | "
            f"{_rate(envs['CY']) if 'CY' in envs else '-'} |"
        )
    lines.append("")
    for caption, picture in drive_pictures:
        lines += [f"![{caption}]({picture})", "", f"*{caption}*", ""]
    if video:
        seconds = video["frames"] / video["fps"]
        lines += [
            f"Video: [{video['path']}]({video['path']}), {video['caption']} ({video['frames']} frames, "
            f"{seconds:.0f} s at {video['fps']} fps).",
            "",
        ]
    loss = finetune.get("loss") or {}
    loss_text = ", ".join(
        f"{key} {loss[key]:.3f}" for key in ("loss", "loss_action", "loss_safe") if key in loss
    )
    lines += [
        f"## 2. A short SAFER-Nav fine-tune on it ({finetune['seconds'] / 60:.1f} min)",
        "",
        f"SAFER-Nav on the frozen {backbone_label}, the study's recipe (standardized segmentation cells, frozen "
        f"random-init segmentation encoder, AdamW 3e-4) for {finetune['steps']} steps ({finetune['pairs']} "
        f"(context, goal) pairs) on {finetune['episodes']} expert runs among training boxes "
        f"({finetune['frames']} frames)" + (f"; last logged {loss_text}." if loss_text else "."),
        "",
        f"## 3. The fine-tune beside the backbone on {count} held-out box corridors",
        "",
        f"Randomized corridors with out-of-distribution boxes, the same {count} for each method, privileged "
        "localization:",
        "",
        "| method | goals | goal % | collisions per run |",
        "|---|---|---|---|",
    ]
    for label, aggregate in comparison.items():
        lines.append(
            f"| {label} | {aggregate['successes']}/{aggregate['trials']} | "
            f"{100 * aggregate['goal_rate']:.0f} | {aggregate['collisions_per_run']:.2f} |"
        )
    lines += [
        "",
        f"A demonstration, not a result: {count} corridors and a fine-tune of {finetune['steps']} steps on "
        f"{finetune['episodes']} runs, where the study's is {STUDY_STEPS} steps on {STUDY_BOX_RUNS} runs "
        "(`make study`); the study's comparison on 100 corridors is `results/sim_study/tables.md`.",
        "",
    ]
    for caption, picture in comparison_pictures:
        lines += [f"![{caption}]({picture})", "", f"*{caption}*", ""]
    lines += ["## Where the time went", "", "| stage | seconds |", "|---|---|"]
    lines += [f"| {stage} | {seconds:.0f} |" for stage, seconds in stages.items()]
    lines += [f"| total | {total:.0f} |", ""]
    text = "\n".join(lines)
    path.write_text(text)
    return text


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when it lies below it (the committed backbone)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def report_from_outputs(demo, stages: list[str], command: str) -> Path:
    """Gather the numbers of a finished demo (a ``demo.Demo``, run by ``command``) from its stages'
    outputs and write ``<out>/report.md``."""
    from lerobot_safernav.policies.registry import policy_spec
    from lerobot_safernav.sim.evaluation.methods import METHODS
    from lerobot_safernav.sim.evaluation.study_report import read_training_log

    out = demo.out
    markers = {s: json.loads(demo.marker(s).read_text()) for s in stages if demo.is_done(s)}
    baseline = policy_spec(demo.scale.backbone).roles[0].methods[0]

    def static(name: str) -> dict:
        results = json.loads((out / name / "results.json").read_text())
        return results["static"].get("robomaster", {})

    drives = {
        "privileged (subgoal from the true route position)": {
            env: methods[baseline.key] for env, methods in static("drive").items()
        },
    }
    comparison = {
        METHODS[method].label: aggregate for method, aggregate in static("random").get("RANDOM", {}).items()
    }
    # the fine-tune's folder is its training seed's (``Study._train``: <work>/safernav/seed<N>)
    log = read_training_log(
        demo.stage_dir("safernav") / f"seed{demo.training_seeds('safernav')[0]}" / "train.log"
    )
    finetune = {
        "steps": markers["safernav"]["steps"],
        "pairs": markers["safernav"]["pairs"],
        "episodes": markers["data_boxes"]["episodes"],
        "frames": markers["data_boxes"]["frames"],
        "seconds": markers["safernav"]["seconds"],
        "loss": log[-1] if log else None,
    }
    drive_pictures = [
        (
            f"{baseline.label} in {env}, privileged localization, trial 0",
            f"drive/trajectories/robomaster_{env}_trial0.png",
        )
        for env in ("TE", "CY")
    ]
    comparison_pictures = [
        (
            f"box corridor {trial}: SAFER-Nav and {baseline.label}",
            f"random/trajectories/robomaster_RANDOM_trial{trial}.png",
        )
        for trial in range(min(3, demo.scale.random_trials))
    ]
    video = None
    if "video" in markers:
        marker = markers["video"]
        video = {
            "path": str(Path(marker["video"]).relative_to(out)),
            "frames": marker["frames"],
            "fps": marker["fps"],
            "caption": f"{baseline.label} in TE, privileged localization, trial 0: camera view and map, 3x real time",
        }
    path = out / REPORT_FILE
    write_demo_report(
        path,
        command=command,
        backbone=_shown(Path(demo.backbone_checkpoint)),
        backbone_label=baseline.label,
        drives=drives,
        finetune=finetune,
        comparison=comparison,
        drive_pictures=drive_pictures,
        comparison_pictures=comparison_pictures,
        video=video,
        stages={s: m["seconds"] for s, m in markers.items()},
    )
    return path
