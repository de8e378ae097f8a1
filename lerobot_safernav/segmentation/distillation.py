"""``safernav-distill-segmenter`` (command line: ``distill_command``): train a :class:`~lerobot_safernav.segmentation.floor_segmenter.FloorSegmenterNet`
on a SAFER-Nav dataset's own (RGB, mask) pairs and report how well it stands in for the teacher.

The teacher is whatever made the dataset's masks (OneFormer for converted HuRoN, the simulator's exact
object ids for simulated data; the dataset's ``mask_source`` says which, and is recorded with the
student). The split is the dataset's own: ``meta/info.json`` ``splits["val"]`` when the conversion
made one, else the last ``ceil(n * val_fraction)`` episodes, the rule ``lerobot-train
--dataset.eval_split`` applies, so the held-out episodes are never trained on.

Besides pixel IoU the report measures what the policy reads from the masks (§4.4, §4.6), on each
held-out frame's 6-frame context window (the frame and its 5 predecessors of the same episode, the
first repeated at the start as LeRobot pads): the perspective obstacle ratio rho, the multi-band
obstacle detection, and the instantaneous blend weight gamma_now, student against teacher.

The split, the training loop (:func:`train_student`), the batched prediction, the curves and the
saved folder serve ``safernav-distill-depth`` (:mod:`depth_distillation`) too.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from lerobot_safernav import schema
from lerobot_safernav.safety.blending import instantaneous_blend_weight
from lerobot_safernav.safety.safe_target import SafeTargetParams, analyze_obstacles
from lerobot_safernav.segmentation.distill_config import DistillConfig, DistillTrainingConfig
from lerobot_safernav.segmentation.distilled import frames_to_tensor
from lerobot_safernav.segmentation.floor_segmenter import METRICS_FILE, FloorSegmenterNet


# ----- split and data -----
def held_out_episodes(info: dict, episode_ids: list[int], val_fraction: float) -> list[int]:
    """Validation episodes: the dataset's ``splits["val"]`` range, else the last ceil(n * fraction)."""
    val = (info.get("splits") or {}).get("val")
    if val:
        start, _, stop = str(val).partition(":")
        return [e for e in episode_ids if int(start) <= e < int(stop)]
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    count = math.ceil(len(episode_ids) * val_fraction)
    return sorted(episode_ids)[-count:]


def load_pairs(root: str | Path) -> dict:
    """RGB (N, H, W, 3) uint8, teacher masks (N, H, W) bool, episode and frame indices, the dataset's
    info and mask source. Placeholder masks are refused (there is nothing to distil)."""
    from dataset_conversion.readback import read_frames

    root = Path(root)
    info_file = root / "meta" / "info.json"
    if not info_file.is_file():
        raise FileNotFoundError(f"{root} is not a LeRobotDataset (no meta/info.json)")
    info = json.loads(info_file.read_text())
    schema.validate_dataset_features(info["features"], source=str(root))
    teacher = schema.require_real_masks(info["features"], source=str(root))
    frames = read_frames(root)
    return {
        "rgb": frames["rgb"],
        "masks": frames["traversable"],
        "episode_index": frames["episode_index"].astype(np.int64),
        "frame_index": frames["frame_index"].astype(np.int64),
        "info": info,
        "teacher": teacher,
    }


def context_windows(masks: np.ndarray, episode_index: np.ndarray, length: int) -> np.ndarray:
    """(N, length, H, W): each frame with its ``length - 1`` predecessors of the same episode, oldest
    first; before an episode's first frame that frame is repeated (LeRobot's padding). Frames must be
    in index order (episodes contiguous)."""
    n = len(masks)
    rows = np.arange(n)[:, None] + np.arange(-length + 1, 1)[None, :]
    starts = np.zeros(n, dtype=np.int64)
    for i in range(1, n):
        starts[i] = starts[i - 1] if episode_index[i] == episode_index[i - 1] else i
    return masks[np.maximum(rows, starts[:, None])]


# ----- metrics -----
def mask_iou(pred: Tensor, target: Tensor) -> float:
    """Intersection over union of the traversable pixels of two bool mask stacks (1.0 when both empty)."""
    pred, target = pred.bool(), target.bool()
    union = (pred | target).sum().item()
    return 1.0 if union == 0 else (pred & target).sum().item() / union


def obstacle_analysis_agreement(
    student: Tensor, teacher: Tensor, params: SafeTargetParams, eta: float, gamma_max: float
) -> dict[str, float]:
    """How far the policy's reading of student masks is from its reading of the teacher's, over
    (B, T, H, W) traversable windows: rho and gamma_now errors, detection agreement and rates."""
    a, b = analyze_obstacles(student, params), analyze_obstacles(teacher, params)
    gamma_a = instantaneous_blend_weight(a.rho, a.detected, eta, gamma_max)
    gamma_b = instantaneous_blend_weight(b.rho, b.detected, eta, gamma_max)
    rho_err, gamma_err = (a.rho - b.rho).abs(), (gamma_a - gamma_b).abs()
    return {
        "rho_mae": float(rho_err.mean()),
        "rho_p95_error": float(rho_err.quantile(0.95)),
        "gamma_now_mae": float(gamma_err.mean()),
        "detection_agreement": float((a.detected == b.detected).float().mean()),
        "detected_rate_student": float(a.detected.float().mean()),
        "detected_rate_teacher": float(b.detected.float().mean()),
        "teacher_mean_rho": float(b.rho.mean()),
    }


def predict(
    model: nn.Module, rgb: np.ndarray, batch_size: int = 64, output: Callable[[Tensor], Tensor] | None = None
) -> Tensor:
    """``output`` (by default the model's forward) of (N, H, W, 3) uint8 frames, in eval mode, batch by
    batch, concatenated: for a :class:`FloorSegmenterNet` the (N, 1, H, W) traversable logits."""
    model.eval()
    output = output or model
    with torch.inference_mode():
        return torch.cat(
            [output(frames_to_tensor(rgb[s : s + batch_size])) for s in range(0, len(rgb), batch_size)]
        )


def predict_masks(model: FloorSegmenterNet, rgb: np.ndarray, batch_size: int = 64) -> Tensor:
    """(N, H, W) bool student masks of (N, H, W, 3) uint8 frames."""
    return predict(model, rgb, batch_size)[:, 0] > 0


def held_out_report(
    model: FloorSegmenterNet, data: dict, val_rows: np.ndarray, config: DistillConfig
) -> dict[str, float]:
    """IoU, pixel accuracy and the obstacle-analysis agreement on the held-out frames."""
    from lerobot_safernav.policies.safernav.configuration_safernav import SaferNavConfig

    pred = predict_masks(model, data["rgb"][val_rows])
    teacher = torch.from_numpy(data["masks"][val_rows])
    policy = SaferNavConfig(device="cpu")
    windows = [
        torch.from_numpy(context_windows(m, data["episode_index"][val_rows], config.context_frames))
        for m in (pred.numpy(), teacher.numpy())
    ]
    report = {
        "frames": len(val_rows),
        "iou": mask_iou(pred, teacher),
        "obstacle_iou": mask_iou(~pred, ~teacher),
        "pixel_accuracy": float((pred == teacher).float().mean()),
    }
    report.update(
        obstacle_analysis_agreement(
            windows[0],
            windows[1],
            SafeTargetParams.from_config(policy),
            policy.blend_eta,
            policy.blend_gamma_max,
        )
    )
    return report


# ----- training -----
def augment(rgb: Tensor, target: Tensor, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """Horizontal flips (the floor rule is left-right symmetric; a range image flips with its frame)
    of frames and their (B, 1, H, W) targets, and brightness/contrast jitter of the frames."""
    flip = torch.rand(len(rgb), generator=generator) < 0.5
    rgb = torch.where(flip[:, None, None, None], rgb.flip(-1), rgb)
    target = torch.where(flip[:, None, None, None], target.flip(-1), target)
    gain = 1.0 + 0.4 * (torch.rand(len(rgb), 1, 1, 1, generator=generator) - 0.5)
    bias = 0.2 * (torch.rand(len(rgb), 1, 1, 1, generator=generator) - 0.5)
    return (rgb * gain + bias).clamp(0.0, 1.0), target


def train_student(
    new_model: Callable[[], nn.Module],
    rgb: np.ndarray,
    targets: Callable[[np.ndarray], Tensor],
    loss_fn: Callable[[Tensor, Tensor], Tensor],
    validate: Callable[[nn.Module], dict[str, float]],
    train_rows: np.ndarray,
    config: DistillTrainingConfig,
    *,
    desc: str,
    metric: str,
    progress: bool = True,
) -> tuple[nn.Module, list[dict]]:
    """The loop of both distillations: ``new_model()`` (built after seeding), AdamW with a one-cycle
    learning rate, ``config.steps`` batches of random training rows of ``rgb`` and their ``targets(rows)``
    (B, 1, H, W), :func:`augment`-ed, ``loss_fn(output, target)``. Returns the model in eval mode and
    the history: step, train loss, and every ``eval_every`` steps and at the last ``validate(model)``
    (whose ``metric`` the progress bar shows)."""
    from tqdm.auto import tqdm

    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    model = new_model()
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimizer, config.lr, total_steps=config.steps)
    history: list[dict] = []
    bar = tqdm(range(1, config.steps + 1), desc=desc, disable=not progress)
    for step in bar:
        model.train()
        rows = train_rows[torch.randint(len(train_rows), (config.batch_size,), generator=generator).numpy()]
        batch, target = augment(frames_to_tensor(rgb[rows]), targets(rows), generator)
        loss = loss_fn(model(batch), target)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        entry = {"step": step, "train_loss": loss.item()}
        if step % config.eval_every == 0 or step == config.steps:
            entry.update(validate(model))
            bar.set_postfix({"loss": f"{entry['train_loss']:.3f}", metric: f"{entry[metric]:.3f}"})
        history.append(entry)
    model.eval()
    return model, history


def train_floor_segmenter(
    data: dict, train_rows: np.ndarray, val_rows: np.ndarray, config: DistillConfig, progress: bool = True
) -> tuple[FloorSegmenterNet, list[dict]]:
    """Train a fresh network with binary cross-entropy on the teacher masks; returns it and the
    history (step, train loss, and every ``eval_every`` steps the validation loss and IoU)."""
    return train_student(
        lambda: FloorSegmenterNet(*config.input_size, teacher=data["teacher"]),
        data["rgb"],
        lambda rows: torch.from_numpy(data["masks"][rows])[:, None].float(),
        F.binary_cross_entropy_with_logits,
        lambda model: validation_metrics(model, data, val_rows),
        train_rows,
        config,
        desc="distilling floor segmenter",
        metric="val_iou",
        progress=progress,
    )


def validation_metrics(model: FloorSegmenterNet, data: dict, val_rows: np.ndarray) -> dict[str, float]:
    logits = predict(model, data["rgb"][val_rows])
    target = torch.from_numpy(data["masks"][val_rows])[:, None]
    loss = F.binary_cross_entropy_with_logits(logits, target.float())
    return {"val_loss": float(loss), "val_iou": mask_iou(logits > 0, target)}


# ----- outputs -----
def plot_training_curves(
    history: list[dict],
    path: Path,
    *,
    loss_label: str,
    metric: str,
    metric_label: str,
    metric_title: str,
    metric_ylim: tuple[float, float] | None = None,
) -> Path:
    """Two panels of a :func:`train_student` history: the train loss (a running mean) and the held-out
    loss, and the held-out ``metric``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [h["step"] for h in history]
    evals = [h for h in history if metric in h]
    fig, (ax_loss, ax_metric) = plt.subplots(1, 2, figsize=(10, 3.6))
    window = max(1, len(history) // 50)
    smooth = np.convolve([h["train_loss"] for h in history], np.ones(window) / window, mode="valid")
    ax_loss.plot(steps[window - 1 :], smooth, label=f"train (mean of {window} steps)")
    ax_loss.plot([h["step"] for h in evals], [h["val_loss"] for h in evals], "o-", label="held-out")
    ax_loss.set(xlabel="step", ylabel=loss_label, yscale="log", title="loss")
    ax_loss.legend()
    ax_metric.plot([h["step"] for h in evals], [h[metric] for h in evals], "o-", color="C2")
    limits = {} if metric_ylim is None else {"ylim": metric_ylim}
    ax_metric.set(xlabel="step", ylabel=metric_label, **limits, title=metric_title)
    ax_metric.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_curves(history: list[dict], path: Path) -> Path:
    return plot_training_curves(
        history,
        path,
        loss_label="binary cross-entropy",
        metric="val_iou",
        metric_label="IoU (traversable)",
        metric_title="held-out IoU vs teacher",
        metric_ylim=(0, 1),
    )


def plot_examples(model: FloorSegmenterNet, data: dict, rows: np.ndarray, path: Path) -> Path:
    """Held-out frames: RGB | teacher | student | disagreement (red: student says floor, blue: misses it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pred = predict_masks(model, data["rgb"][rows]).numpy()
    fig, axes = plt.subplots(len(rows), 4, figsize=(8, 1.6 * len(rows)), squeeze=False)
    for r, (row, student) in enumerate(zip(rows, pred)):
        teacher = data["masks"][row]
        diff = np.zeros((*teacher.shape, 3))
        diff[student & ~teacher] = (1, 0, 0)
        diff[~student & teacher] = (0, 0, 1)
        for c, (img, title) in enumerate(
            ((data["rgb"][row], "RGB"), (teacher, "teacher"), (student, "student"), (diff, "difference"))
        ):
            axes[r, c].imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=1)
            axes[r, c].set_axis_off()
            if r == 0:
                axes[r, c].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def model_card(report: dict) -> str:
    m, teacher = report["held_out"], report["teacher"] or {}
    source = ", ".join(f"{k}={v}" for k, v in teacher.items() if k != "placeholder" and v is not None)
    return f"""---
library_name: lerobot-safernav
tags: [robotics, navigation, traversability, semantic-segmentation, safernav]
---
# Floor segmenter distilled for SAFER-Nav

torchvision LR-ASPP MobileNetV3-Large (random init), input {report["input_size"][0]}x{report["input_size"][1]},
one traversable logit per pixel, trained by `safernav-distill-segmenter` on the masks of the dataset
`{report["dataset"]}`: teacher {source or "unrecorded"}.

Held-out episodes {report["val_episodes"]} ({m["frames"]} frames), student against teacher:

| metric | value |
|---|---|
| IoU (traversable) | {m["iou"]:.3f} |
| IoU (obstacle) | {m["obstacle_iou"]:.3f} |
| pixel accuracy | {m["pixel_accuracy"]:.3f} |
| rho mean abs error | {m["rho_mae"]:.4f} (teacher's mean rho {m["teacher_mean_rho"]:.3f}) |
| multi-band detection agreement | {m["detection_agreement"]:.3f} |
| gamma_now mean abs error | {m["gamma_now_mae"]:.4f} |

Use: `--segmenter distilled:<this folder or Hub id>` (safernav-convert, safernav-replay, the ROS 2 node,
`safernav-sim benchmark --segmenter`), or `DistilledSegmenter("<id>")` with a `Navigator`.
Training: {report["config"]["steps"]} steps, batch {report["config"]["batch_size"]}, {report["train_seconds"]:.0f} s.
"""


def save_student(model: nn.Module, report: dict, out: Path, metrics_file: str, card: str) -> None:
    """A distilled network's folder: its weights and config, the report as ``metrics_file``, the card."""
    model.save_pretrained(out)
    (out / metrics_file).write_text(json.dumps(report, indent=2))
    (out / "README.md").write_text(card)


def write_folder(model: FloorSegmenterNet, report: dict, out: Path) -> None:
    save_student(model, report, out, METRICS_FILE, model_card(report))
