"""``safernav-distill-depth``: train a :class:`~lerobot_safernav.segmentation.depth_net.MonocularDepthNet`
on a simulated dataset's frames and their exact depth, and report its error on held-out episodes.

Data: the frames of a ``safernav-sim generate`` dataset (the ones ``safernav-distill-segmenter``
distils the floor segmenter from: the same data budget) with the simulator's exact range image of
each, re-rendered from the episode's recorded layout (``sim_episodes.json``) at the frame's stored
pose (:func:`render_depth_pairs`). The split is the floor segmenter's rule
(:func:`~lerobot_safernav.segmentation.distillation.held_out_episodes`): the dataset's ``splits["val"]``,
else the last ``ceil(n * val_fraction)`` episodes.

Training: the floor segmenter's loop (:func:`~lerobot_safernav.segmentation.distillation.train_student`)
with L1 on log range (every pixel; rays that hit nothing count as the network's far limit),
horizontal flips and brightness/contrast jitter. The loss is metric, not scale-invariant: CARE
turns the depth into metric obstacle points, so a depth right only up to scale is of no use to it.

Report (``depth_distillation.json``, the model card): AbsRel, RMSE [m] and delta < 1.25 of the
predicted range against the exact one over the held-out frames' pixels with finite depth (1) within
CARE's proximity threshold (forward distance 0 < Z <= threshold, the robot's CARE parameters),
(2) of those, the pixels CARE's filter turns into obstacles from the exact depth (not floor, no
higher than 5 cm above the camera, inside its top view), (3) all finite pixels up to the far limit; and CARE's rotation of a
straight trajectory from predicted against exact depth on each held-out frame.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import Tensor
from torch.nn import functional as F

from lerobot_safernav import schema
from lerobot_safernav.segmentation.depth_net import METRICS_FILE, MonocularDepthNet
from lerobot_safernav.segmentation.distill_config import MAX_DEPTH_M, MIN_DEPTH_M, DepthDistillConfig  # noqa: F401
from lerobot_safernav.segmentation.distillation import (
    plot_training_curves,
    predict,
    save_student,
    train_student,
)

RGB_TOLERANCE = 2
"""Largest |stored - re-rendered| RGB value accepted: 0 for PNG datasets, lossless H.264 (``--storage
video``) is within 2/255."""
STRAIGHT_SPACING_M = (
    0.25  # spacing of the straight 5-waypoint trajectory CARE corrects in the agreement check
)


# ----- data -----
def render_depth_pairs(root: str | Path) -> dict:
    """RGB (N, H, W, 3) uint8, exact range images (N, H, W) float32 (inf: the ray hits nothing),
    traversable masks, episode indices, the robots (``robot``: their names joined, ``robots``: each
    frame's), the dataset's info, of a simulated dataset.

    The dataset does not store depth. Its sidecar records each episode's layout seed and the dataset
    each frame's pose, at whose float32 value the generator rendered the frame (``sim.datagen``), so
    re-rendering gives the exact depth of every stored frame without a new dataset feature or a new
    dataset: existing simulated datasets serve as they are, and the depth network sees exactly the
    frames the floor segmenter is distilled from. Each re-rendered RGB is compared with the stored
    one, so a sidecar that does not describe the dataset is refused."""
    from dataset_conversion.readback import read_frames
    from lerobot_safernav.sim.datagen import SIDECAR, episode_layout, load_sidecar
    from lerobot_safernav.sim.world.camera import get_robot
    from lerobot_safernav.sim.world.render import Renderer

    root = Path(root)
    info_file = root / "meta" / "info.json"
    if not info_file.is_file():
        raise FileNotFoundError(f"{root} is not a LeRobotDataset (no meta/info.json)")
    if not (root / SIDECAR).is_file():
        raise FileNotFoundError(
            f"{root} has no {SIDECAR}: the exact depth is re-rendered from the layouts a simulated "
            "dataset records (make one with safernav-sim generate)"
        )
    info = json.loads(info_file.read_text())
    schema.validate_dataset_features(info["features"], source=str(root))
    entries = load_sidecar(root)["episodes"]
    frames = read_frames(root)
    episode_index = frames["episode_index"].astype(np.int64)
    counts = np.bincount(episode_index, minlength=len(entries))
    recorded = [int(e["num_frames"]) for e in entries]
    if len(counts) != len(entries) or counts.tolist() != recorded:
        raise ValueError(
            f"{root / SIDECAR}: records {len(entries)} episodes of {sum(recorded)} frames, the dataset has "
            f"{len(counts)} of {len(episode_index)}"
        )
    names = sorted({e["robot"] for e in entries})
    height, width = frames["rgb"].shape[1:3]
    # each episode re-rendered through its own robot's camera (a dataset of several robots' cameras)
    renderers = {name: Renderer(get_robot(name).camera, height, width) for name in names}
    robots = np.empty(len(episode_index), dtype=object)
    depth = np.empty((len(episode_index), height, width), dtype=np.float32)
    poses = frames[schema.POSE_KEY].astype(np.float64)  # the float32 stored poses, as rendered
    from tqdm.auto import tqdm

    for entry in tqdm(entries, desc="rendering exact depth", leave=False):
        layout = episode_layout(entry)
        for row in np.flatnonzero(episode_index == entry["episode_index"]):
            robots[row] = entry["robot"]
            frame = renderers[entry["robot"]].render(layout.world, poses[row])
            error = np.abs(frame.rgb.astype(np.int16) - frames["rgb"][row].astype(np.int16)).max()
            if error > RGB_TOLERANCE:
                raise ValueError(
                    f"{root}: frame {row} (episode {entry['episode_index']}) differs from its re-rendering "
                    f"by {error}/255; {SIDECAR} does not describe this dataset"
                )
            depth[row] = frame.depth
    return {
        "rgb": frames["rgb"],
        "depth": depth,
        "masks": frames["traversable"],
        "episode_index": episode_index,
        "robot": ", ".join(names),
        "robots": robots,
        "info": info,
    }


def log_depth_targets(depth: np.ndarray | Tensor, min_depth: float, max_depth: float) -> Tensor:
    """log of the range clamped to [min_depth, max_depth]; rays that hit nothing (inf) -> log max_depth."""
    depth = torch.as_tensor(depth, dtype=torch.float32)
    depth = torch.where(torch.isfinite(depth), depth, torch.full_like(depth, max_depth))
    return depth.clamp(min_depth, max_depth).log()


# ----- metrics -----
def depth_errors(pred: np.ndarray, exact: np.ndarray, valid: np.ndarray) -> dict[str, float | int | None]:
    """AbsRel (mean |pred - exact| / exact), RMSE [m] and delta1 (share with max(pred/exact,
    exact/pred) < 1.25) over the ``valid`` pixels; None without a valid pixel."""
    p, t = np.asarray(pred, dtype=np.float64)[valid], np.asarray(exact, dtype=np.float64)[valid]
    if len(t) == 0:
        return {"pixels": 0, "abs_rel": None, "rmse": None, "delta1": None}
    return {
        "pixels": int(len(t)),
        "abs_rel": float(np.mean(np.abs(p - t) / t)),
        "rmse": float(np.sqrt(np.mean((p - t) ** 2))),
        "delta1": float(np.mean(np.maximum(p / t, t / p) < 1.25)),
    }


def care_pixel_groups(exact: np.ndarray, camera, params, max_depth: float) -> dict[str, np.ndarray]:
    """Boolean (N, H, W) pixel sets of exact range images: ``care_range`` (finite, forward distance
    0 < Z <= the proximity threshold), ``care_obstacles`` (of those, the pixels CARE's filter keeps:
    at least ``ground_clearance`` above the floor, no higher than 5 cm above the camera, inside its top
    view), ``all`` (finite, up to ``max_depth``)."""
    from lerobot_safernav.sim.evaluation.care import VERTICAL_THRESHOLD_M

    rays = camera.ray_directions(*exact.shape[1:])  # robot frame: x forward, y left, z up
    finite = np.isfinite(exact)
    safe = np.where(finite, exact, 0.0)
    forward, left, up = safe * rays[..., 0], safe * rays[..., 1], safe * rays[..., 2]
    in_range = finite & (forward > 0) & (forward <= params.proximity_threshold)
    obstacle = in_range & (up <= VERTICAL_THRESHOLD_M) & (camera.height_m + up >= params.ground_clearance)
    # inside CARE's top view: +-threshold/2 laterally, threshold ahead after the safety margin
    obstacle &= (np.abs(left) <= params.proximity_threshold / 2) & (
        forward - params.safety_margin <= params.proximity_threshold
    )
    return {"care_range": in_range, "care_obstacles": obstacle, "all": finite & (exact <= max_depth)}


def care_agreement(pred: np.ndarray, exact: np.ndarray, camera, params) -> dict[str, float]:
    """CARE's rotation of a straight 5-waypoint trajectory (0.25 m spacing) from each predicted range
    image against the exact one: mean |angle difference| [rad], the shares of frames where each
    rotates at all, and the share where both agree on rotating or not."""
    from lerobot_safernav.sim.evaluation.care import care_correct

    steps = np.arange(1, 6)[:, None] * STRAIGHT_SPACING_M
    straight = np.concatenate([steps, np.zeros((5, 1)), np.ones((5, 1)), np.zeros((5, 1))], axis=1)
    angles = np.array(
        [[care_correct(straight, d, camera, params)[1] for d in (p, e)] for p, e in zip(pred, exact)]
    )
    fires = np.abs(angles) > 1e-9
    return {
        "care_angle_mae": float(np.mean(np.abs(angles[:, 0] - angles[:, 1]))),
        "care_rotates_rate_student": float(fires[:, 0].mean()),
        "care_rotates_rate_exact": float(fires[:, 1].mean()),
        "care_rotates_agreement": float((fires[:, 0] == fires[:, 1]).mean()),
    }


def predict_depth(model: MonocularDepthNet, rgb: np.ndarray, batch_size: int = 64) -> np.ndarray:
    """(N, H, W) float32 predicted ranges of (N, H, W, 3) uint8 frames, in eval mode."""
    return predict(model, rgb, batch_size, model.depth).numpy()


def held_out_report(model: MonocularDepthNet, data: dict, val_rows: np.ndarray) -> dict:
    """The error groups of :func:`care_pixel_groups` and :func:`care_agreement` on the held-out frames, each
    frame with its own robot's camera and CARE parameters (the agreement a mean over all frames)."""
    from lerobot_safernav.sim.evaluation.care import CARE_PARAMS
    from lerobot_safernav.sim.world.camera import get_robot

    pred, exact = predict_depth(model, data["rgb"][val_rows]), data["depth"][val_rows]
    robots = np.asarray(data["robots"])[val_rows]
    names = sorted(set(robots.tolist()))
    groups = {name: np.zeros(exact.shape, dtype=bool) for name in ("care_range", "care_obstacles", "all")}
    agreement = []
    for robot in names:
        rows = robots == robot
        camera, params = get_robot(robot).camera, CARE_PARAMS[robot]
        for name, valid in care_pixel_groups(exact[rows], camera, params, model.max_depth).items():
            groups[name][rows] = valid
        agreement.append((int(rows.sum()), care_agreement(pred[rows], exact[rows], camera, params)))
    report: dict = {
        "frames": len(val_rows),
        "robot": ", ".join(names),
        "care_proximity_threshold_m": {r: CARE_PARAMS[r].proximity_threshold for r in names},
    }
    report.update({name: depth_errors(pred, exact, valid) for name, valid in groups.items()})
    report.update(
        {
            key: sum(count * values[key] for count, values in agreement) / len(val_rows)
            for key in agreement[0][1]
        }
    )
    return report


# ----- training -----
def validation_metrics(
    model: MonocularDepthNet, data: dict, val_rows: np.ndarray, config
) -> dict[str, float]:
    pred = predict_depth(model, data["rgb"][val_rows])
    exact = data["depth"][val_rows]
    target = log_depth_targets(exact, config.min_depth, config.max_depth)
    loss = F.l1_loss(torch.from_numpy(pred).log(), target)
    errors = depth_errors(pred, exact, np.isfinite(exact) & (exact <= config.max_depth))
    return {"val_loss": float(loss), "val_abs_rel": errors["abs_rel"], "val_rmse": errors["rmse"]}


def train_depth_net(
    data: dict,
    train_rows: np.ndarray,
    val_rows: np.ndarray,
    config: DepthDistillConfig,
    progress: bool = True,
) -> tuple[MonocularDepthNet, list[dict]]:
    """Train a fresh network with L1 on log range; returns it and the history (step, train loss, and
    every ``eval_every`` steps the held-out loss, AbsRel and RMSE over all finite pixels)."""
    return train_student(
        lambda: MonocularDepthNet(
            *config.input_size,
            min_depth=config.min_depth,
            max_depth=config.max_depth,
            teacher={"backend": "simulator", "exact": True, "quantity": "range along the ray [m]"},
        ),
        data["rgb"],
        lambda rows: log_depth_targets(data["depth"][rows], config.min_depth, config.max_depth)[:, None],
        F.l1_loss,
        lambda model: validation_metrics(model, data, val_rows, config),
        train_rows,
        config,
        desc="distilling depth network",
        metric="val_abs_rel",
        progress=progress,
    )


# ----- outputs -----
def plot_curves(history: list[dict], path: Path) -> Path:
    return plot_training_curves(
        history,
        path,
        loss_label="L1 of log range",
        metric="val_abs_rel",
        metric_label="AbsRel (all finite pixels)",
        metric_title="held-out AbsRel vs exact depth",
    )


def _fmt(value, digits=3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def model_card(report: dict) -> str:
    m = report["held_out"]
    thresholds = ", ".join(f"{v:g} m ({robot})" for robot, v in m["care_proximity_threshold_m"].items())
    rows = "\n".join(
        f"| {label} | {m[key]['pixels']} | {_fmt(m[key]['abs_rel'])} | {_fmt(m[key]['rmse'])} | "
        f"{_fmt(m[key]['delta1'])} |"
        for key, label in (
            ("care_range", f"within CARE's range (0 < Z <= {thresholds})"),
            ("care_obstacles", "CARE's obstacle pixels (exact depth)"),
            ("all", f"all finite (<= {report['config']['max_depth']:g} m)"),
        )
    )
    return f"""---
library_name: lerobot-safernav
tags: [robotics, navigation, monocular-depth, safernav, care]
---
# Monocular depth network distilled in the simulator (camera-only CARE)

torchvision LR-ASPP MobileNetV3-Large (random init), input {report["input_size"][0]}x{report["input_size"][1]},
one log-range output per pixel, trained by `safernav-distill-depth` on the frames of the simulated
dataset `{report["dataset"]}` and their exact range images (re-rendered from the recorded layouts).

Held-out episodes {report["val_episodes"]} ({m["frames"]} frames, robot {m["robot"]}), against the exact depth:

| pixels | count | AbsRel | RMSE [m] | delta<1.25 |
|---|---|---|---|---|
{rows}

CARE's rotation of a straight trajectory, predicted vs exact depth: mean |difference| {m["care_angle_mae"]:.3f} rad;
rotates on {m["care_rotates_rate_student"]:.3f} of the frames (exact depth: {m["care_rotates_rate_exact"]:.3f}),
agreement {m["care_rotates_agreement"]:.3f}.

Use: `safernav-sim benchmark --depth distilled:<this folder or Hub id>` (rows `+care-camera`).
Training: {report["config"]["steps"]} steps, batch {report["config"]["batch_size"]}, {report["train_seconds"]:.0f} s.
"""


def write_folder(model: MonocularDepthNet, report: dict, out: Path) -> None:
    save_student(model, report, out, METRICS_FILE, model_card(report))
