"""Where a training run stands: held-out open-loop numbers at every checkpoint of a ``lerobot-train`` run,
and optionally gate G1 (closed loop, privileged localization, obstacle-free TE + CY, RoboMaster).

    .venv/bin/python scripts/learning_curve.py <run dir> --heldout <dataset root> [--tecy <dataset root>]
        [--windows 160] [--g1-trials 5] --out results/sim_study/learning_curve

For each ``<run>/checkpoints/NNNNNN/pretrained_model``, the same (context, goal) pairs of the held-out
dataset (windows drawn with a fixed seed, goals by ViNT's rule through the policy's own pair layout,
eval mode) give:

* distance MSE beside a constant predictor's (the held-out labels' variance) and the correlation of
  the prediction with the label, over every pair with a full context and horizon;
* waypoint MSE (the 5 waypoints' x, y, cos, sin in network units, as ViNT's loss) beside the mean
  predictor's, over the pairs the action loss applies to, and the lateral (y) MSE separately.

A network at the mean predictor has MSEs equal to the baselines'. ``--tecy`` adds the same numbers
(keys prefixed ``tecy_``) on expert data in the obstacle-free TE and CY where G1 runs
(``safernav-sim generate --layouts te,cy --no-obstacles``). Writes ``curve.json`` and ``curve.png``
under ``--out``.

For a ``safernav`` run, ``--boxes <dataset root> --baseline <backbone policy>`` adds where its avoidance
stands (keys prefixed ``boxes_``; :func:`avoidance_numbers`): on held-out expert runs among boxes, the
same pairs through SAFER-Nav and through the backbone policy it was fine-tuned on, split by whether the
context's masks call for avoidance (the safe target's rule, paper §4.4).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

import lerobot_safernav  # noqa: F401  (registers the policy types)
from lerobot_safernav.checkpoints.check_checkpoint import load_policy
from lerobot_safernav.policies.policy_common import training_inputs
from lerobot_safernav.sim.evaluation.study import pairs_per_window


def heldout_windows(policy, root: Path, windows: int, seed: int) -> list[dict[str, torch.Tensor]]:
    """``windows`` LeRobot windows of the held-out dataset with the policy's delta indices, in
    batches of 16, the rows drawn with ``seed`` (the same rows for every checkpoint of a run)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    dataset = LeRobotDataset(
        f"local/{root.name}", root=root, delta_timestamps=resolve_delta_timestamps(policy.config, meta)
    )
    generator = torch.Generator().manual_seed(seed)
    rows = torch.randperm(len(dataset), generator=generator)[:windows].tolist()
    batches = []
    for start in range(0, len(rows), 16):
        items = [dataset[i] for i in rows[start : start + 16]]
        batches.append(
            {
                k: torch.stack([item[k] for item in items])
                for k, v in items[0].items()
                if isinstance(v, torch.Tensor)
            }
        )
    return batches


@torch.no_grad()
def open_loop(checkpoint: Path, root: Path, windows: int, seed: int) -> dict[str, float]:
    policy, pre, _ = load_policy(str(checkpoint))
    policy.eval()
    distances, labels, actions, targets = [], [], [], []
    for index, batch in enumerate(heldout_windows(policy, root, windows, seed)):
        batch = pre(batch)
        torch.manual_seed(seed + index)  # the same goal draws for every checkpoint
        inputs = training_inputs(batch, policy.config)
        out = policy.training_outputs(inputs, batch)
        valid, acting = inputs.goals.valid, inputs.goals.action_mask
        distances.append(out.distance[:, 0][valid])
        labels.append(inputs.goals.distance[valid])
        if out.action is not None and acting.any():
            actions.append(out.action[acting])
            targets.append(inputs.labels[acting])
    predicted, label = torch.cat(distances), torch.cat(labels)
    result = {
        "pairs": int(label.numel()),
        "distance_mse": ((predicted - label) ** 2).mean().item(),
        "distance_mse_constant": label.var(unbiased=False).item(),
        "distance_correlation": torch.corrcoef(torch.stack([predicted, label]))[0, 1].item(),
    }
    if actions:
        action, target = torch.cat(actions), torch.cat(targets)
        mean = target.mean(dim=0, keepdim=True)
        result.update(
            action_pairs=int(target.shape[0]),
            waypoint_mse=((action - target) ** 2).mean().item(),
            waypoint_mse_mean_predictor=((mean - target) ** 2).mean().item(),
            lateral_mse=((action[..., 1] - target[..., 1]) ** 2).mean().item(),
            lateral_mse_mean_predictor=((mean[..., 1] - target[..., 1]) ** 2).mean().item(),
        )
    return result


def lateral_mse(action: torch.Tensor, target: torch.Tensor) -> float:
    return ((action[..., 1] - target[..., 1]) ** 2).mean().item()


@torch.no_grad()
def avoidance_numbers(
    checkpoint: Path, baseline: Path, root: Path, windows: int, seed: int
) -> dict[str, float]:
    """Does SAFER-Nav's path bend round the boxes where the expert's does, and more than its backbone's?

    On the pairs of held-out box data that the action loss applies to, split into those whose context
    masks call for avoidance (``avoidance_offset``'s ``required``, the rule of the safe target) and the
    rest: the lateral MSE against the expert's waypoints of SAFER-Nav's main action, its
    segmentation-only action, their blend at inference (``blend_weight`` from a reset) and the backbone
    policy's action; the segmentation-only action's MSE against its own training target (the safe
    target); and, on the avoiding pairs where the expert's last waypoint lies off the backbone's by more
    than 0.5 (0.1 m at 0.2 m per unit), the share where SAFER-Nav's moves from the backbone's towards
    the expert's side (0.5: no better than chance).
    """
    from lerobot_safernav.safety.blending import blend_actions
    from lerobot_safernav.safety.safe_target import analyze_obstacles, safe_target

    policy, pre, _ = load_policy(str(checkpoint))
    base, base_pre, _ = load_policy(str(baseline))
    if not policy.config.uses_masks:
        raise ValueError(
            f"{checkpoint} is a {policy.config.type} policy; the avoidance numbers need safernav"
        )
    cfg, params = policy.config, policy.safe_params
    rows: dict[str, list[torch.Tensor]] = {
        k: [] for k in ("main", "seg", "blend", "base", "label", "safe", "req")
    }
    for index, raw in enumerate(heldout_windows(policy, root, windows, seed)):
        batch, base_batch = pre(dict(raw)), base_pre(dict(raw))
        torch.manual_seed(seed + index)
        inputs = training_inputs(batch, cfg)
        out = policy.training_outputs(inputs, batch)
        torch.manual_seed(seed + index)
        base_inputs = training_inputs(base_batch, base.config)
        if not torch.equal(base_inputs.goals.source_frame, inputs.goals.source_frame):
            raise ValueError(
                f"{baseline} draws other pairs than {checkpoint}: give both the same pair layout"
            )
        base_out = base.training_outputs(base_inputs, base_batch)
        masks = inputs.masks
        target = safe_target(
            inputs.labels,
            analyze_obstacles(masks[:, :, 0], params),
            params,
            cfg.metric_waypoint_spacing,
            cfg.fps,
            cfg.safe_lateral_clamp,
        )
        acting = inputs.goals.action_mask
        gamma = policy.blend_weight(masks, None)
        for key, value in (
            ("main", out.action),
            ("seg", out.seg_action),
            ("blend", blend_actions(out.action, out.seg_action, gamma)),
            ("base", base_out.action),
            ("label", inputs.labels),
            ("safe", target.actions),
            ("req", target.required),
        ):
            rows[key].append(value[acting])
    got = {k: torch.cat(v) for k, v in rows.items()}
    required = got["req"].bool()
    result: dict[str, float] = {
        "boxes_action_pairs": int(required.numel()),
        "boxes_avoid_pairs": int(required.sum()),
    }
    for subset, keep in (("avoid", required), ("other", ~required)):
        if not keep.any():
            continue
        label = got["label"][keep]
        for key in ("main", "seg", "blend", "base"):
            result[f"boxes_{subset}_lateral_mse_{key}"] = lateral_mse(got[key][keep], label)
        result[f"boxes_{subset}_lateral_mse_mean_predictor"] = lateral_mse(label.mean(0, keepdim=True), label)
        result[f"boxes_{subset}_seg_safe_mse"] = ((got["seg"][keep] - got["safe"][keep]) ** 2).mean().item()
    apart = got["label"][:, -1, 1] - got["base"][:, -1, 1]
    judged = required & (apart.abs() > 0.5)
    if judged.any():
        for key in ("main", "blend"):
            moved = got[key][:, -1, 1] - got["base"][:, -1, 1]
            toward = (torch.sign(moved[judged]) == torch.sign(apart[judged])).float().mean().item()
            result[f"boxes_toward_expert_{key}"] = toward
        result["boxes_toward_expert_pairs"] = int(judged.sum())
    return result


def tecy_numbers(checkpoint: Path, root: Path, windows: int, seed: int) -> dict[str, float]:
    """``open_loop`` on the TE/CY expert data, its keys prefixed ``tecy_``."""
    return {f"tecy_{key}": value for key, value in open_loop(checkpoint, root, windows, seed).items()}


def g1_goal_rate(checkpoint: Path, trials: int, out: Path) -> dict[str, float]:
    """Gate G1 as the full-scale study runs it: the checkpoint's policy (its type's first benchmark row:
    ViNT for ``vint``, GNM for ``gnm``) with privileged localization in obstacle-free TE and CY on the
    RoboMaster, ``trials`` per env."""
    from lerobot_safernav.policies.configuration_navigation import load_policy_config
    from lerobot_safernav.policies.registry import policy_spec
    from lerobot_safernav.sim.evaluation.benchmark import run_benchmark
    from lerobot_safernav.sim.evaluation.study import Study, goal_rate_summary
    from lerobot_safernav.sim.evaluation.study_scales import SCALES

    study = Study(SCALES["full"], out=out, work=out)
    settings = study.benchmark_settings(
        robots=["robomaster"],
        obstacles=False,
        dynamic=[],
        trials=trials,
        localization="privileged",
        plots=False,
    )
    role = policy_spec(load_policy_config(str(checkpoint)).type).roles[0]
    report = run_benchmark({role.name: str(checkpoint)}, [role.methods[0].key], settings, out)
    summary = goal_rate_summary(report)
    return {f"g1_{key}": value for key, value in summary.items()}


def plot(points: list[dict], path: Path, title: str, heldout_label: str = "unseen random") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = [p["pairs_seen"] / 1000 for p in points]
    panels = [
        ("distance MSE", "distance_mse", "distance_mse_constant", "constant"),
        ("waypoint MSE", "waypoint_mse", "waypoint_mse_mean_predictor", "mean predictor"),
        ("lateral MSE", "lateral_mse", "lateral_mse_mean_predictor", "mean predictor"),
    ]
    g1 = [p for p in points if "g1_goal_rate" in p]
    boxes = [p for p in points if "boxes_avoid_lateral_mse_main" in p]
    count = 3 + bool(g1) + bool(boxes)
    figure, axes = plt.subplots(1, count, figsize=(4 * count, 3.4))
    tecy = any("tecy_pairs" in p for p in points)
    for axis, (name, key, baseline, label) in zip(axes, panels):
        axis.plot(pairs, [p.get(key, float("nan")) for p in points], "o-", color="C0", label=heldout_label)
        axis.plot(
            pairs, [p.get(baseline, float("nan")) for p in points], "x--", color="C0", alpha=0.5, label=label
        )
        if tecy:
            axis.plot(
                pairs, [p.get(f"tecy_{key}", float("nan")) for p in points], "s-", color="C1", label="TE/CY"
            )
            axis.plot(
                pairs, [p.get(f"tecy_{baseline}", float("nan")) for p in points], "x--", color="C1", alpha=0.5,
                label=f"TE/CY {label}",
            )  # fmt: skip
        axis.set_xlabel("training pairs seen (thousands)")
        axis.set_title(name)
        axis.legend()
    if g1:
        axes[3].plot([p["pairs_seen"] / 1000 for p in g1], [100 * p["g1_goal_rate"] for p in g1], "o-")
        axes[3].axhline(90, color="grey", linestyle="--", label="G1 needs 90 %")
        axes[3].set_ylim(-5, 105)
        axes[3].set_title("G1 goal rate (%)")
        axes[3].set_xlabel("training pairs seen (thousands)")
        axes[3].legend()
    if boxes:
        axis = axes[-1]
        seen = [p["pairs_seen"] / 1000 for p in boxes]
        for key, label, style in (
            ("main", "SAFER-Nav main", "o-"),
            ("seg", "seg-only", "^-"),
            ("blend", "blended", "s-"),
            ("base", "backbone", "x--"),
            ("mean_predictor", "mean predictor", ":"),
        ):
            axis.plot(seen, [p[f"boxes_avoid_lateral_mse_{key}"] for p in boxes], style, label=label)
        axis.set_title(f"boxes, avoiding pairs ({boxes[-1]['boxes_avoid_pairs']}): lateral MSE")
        axis.set_xlabel("training pairs seen (thousands)")
        axis.legend(fontsize=7)
    figure.suptitle(title)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="the lerobot-train --output_dir")
    parser.add_argument("--heldout", type=Path, required=True, help="a held-out dataset root")
    parser.add_argument("--tecy", type=Path, default=None, help="expert data in the obstacle-free TE / CY")
    parser.add_argument("--windows", type=int, default=160)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--g1-trials", type=int, default=0, help="G1 trials per env at each checkpoint (0: none)"
    )
    parser.add_argument("--g1-last-only", action="store_true", help="G1 at the last checkpoint only")
    parser.add_argument(
        "--boxes", type=Path, default=None, help="held-out expert data among boxes (safernav runs)"
    )
    parser.add_argument("--baseline", type=Path, default=None, help="the backbone policy, with --boxes")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--title", default="")
    parser.add_argument(
        "--heldout-label", default="unseen random", help="what the --heldout data is, for the plot's legend"
    )
    args = parser.parse_args()

    if (args.boxes is None) != (args.baseline is None):
        parser.error("--boxes and --baseline go together")
    args.out.mkdir(parents=True, exist_ok=True)
    checkpoints = sorted(p for p in (args.run / "checkpoints").glob("[0-9]*") if p.is_dir())
    if not checkpoints:
        parser.error(f"{args.run}/checkpoints holds no numbered checkpoint")
    points = []
    (args.out / "points").mkdir(exist_ok=True)
    for position, folder in enumerate(checkpoints):
        done = args.out / "points" / f"{folder.name}.json"
        model = folder / "pretrained_model"
        if folder.name != "last" and done.is_file():  # resumable: a checkpoint evaluated before is kept
            point = json.loads(done.read_text())
            if args.tecy is not None and "tecy_pairs" not in point:
                point.update(tecy_numbers(model, args.tecy, args.windows, args.seed))
                done.write_text(json.dumps(point))
            if args.boxes is not None and "boxes_action_pairs" not in point:
                point.update(avoidance_numbers(model, args.baseline, args.boxes, args.windows, args.seed))
                done.write_text(json.dumps(point))
            points.append(point)
            continue
        train = json.loads((model / "train_config.json").read_text())
        step = int(folder.name)
        point = {"step": step, "pairs_seen": step * train["batch_size"] * pairs_per_window(train["policy"])}
        point.update(open_loop(model, args.heldout, args.windows, args.seed))
        if args.tecy is not None:
            point.update(tecy_numbers(model, args.tecy, args.windows, args.seed))
        if args.boxes is not None:
            point.update(avoidance_numbers(model, args.baseline, args.boxes, args.windows, args.seed))
        if args.g1_trials and (not args.g1_last_only or position == len(checkpoints) - 1):
            point.update(g1_goal_rate(model, args.g1_trials, args.out / f"g1_{step:06d}"))
        points.append(point)
        done.write_text(json.dumps(point))
        print(json.dumps(point), flush=True)
    (args.out / "curve.json").write_text(json.dumps(points, indent=1))
    plot(points, args.out / "curve.png", args.title or str(args.run), args.heldout_label)
    print(f"wrote {args.out / 'curve.json'} and {args.out / 'curve.png'}")


if __name__ == "__main__":
    main()
