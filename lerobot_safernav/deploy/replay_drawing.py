"""What ``safernav-replay`` draws: the per-frame panel (the cropped frame with its mask, a top-down view
of the main, segmentation-only and blended actions), the path plot and the video."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from lerobot_safernav.deploy.commands import Command

GAMMA_CMAP = "viridis"


def _top_down(ax, waypoints: np.ndarray, **style) -> None:
    """Robot-frame (x forward, y left) waypoints, drawn with x up and y to the left."""
    xy = np.concatenate([np.zeros((1, 2)), np.asarray(waypoints)[:, :2]], axis=0)
    ax.plot(-xy[:, 1], xy[:, 0], **style)


def _view_extent(cmd: Command, spacing: float) -> float:
    reach = max(6.0 * spacing, cmd.v * 1.0)  # the (v, w) arc is drawn for 1 s
    for chunk in (cmd.chunk, cmd.main_chunk, cmd.seg_chunk):
        if chunk is not None:
            reach = max(reach, float(np.abs(chunk[:, :2]).max()))
    return 1.15 * reach


def mask_overlay(frame: np.ndarray, mask: np.ndarray | None, alpha: float = 0.45) -> np.ndarray:
    """The frame with non-traversable pixels tinted red (mask resized to the frame by nearest)."""
    if mask is None:
        return frame
    from lerobot_safernav.image_ops import resize_mask_nearest

    traversable = resize_mask_nearest(np.asarray(mask) != 0, (frame.shape[1], frame.shape[0]))
    out = frame.astype(np.float32)
    red = np.array([255.0, 0.0, 0.0])
    out[~traversable] = (1 - alpha) * out[~traversable] + alpha * red
    return out.astype(np.uint8)


def status_text(cmd: Command, index: int, num_nodes: int) -> str:
    gamma = "n/a" if cmd.gamma is None else f"{cmd.gamma:.2f}"
    lines = [
        f"frame {index}  t={cmd.timestamp:.2f}s  {'step' if cmd.stepped else 'hold'}",
        f"node {cmd.closest_node}/{num_nodes - 1}  gamma={gamma}",
        f"v={cmd.v:.2f} m/s  w={cmd.w:+.2f} rad/s",
    ]
    if cmd.distances is not None:
        lines.append(
            f"min dist {float(np.min(cmd.distances)):.1f} @ node {cmd.candidate_start + int(np.argmin(cmd.distances))}"
        )
    if cmd.stopped_reason:
        lines.append(f"STOP: {cmd.stopped_reason}")
    return "\n".join(lines)


class FrameRenderer:
    """Reuses one matplotlib figure for all frames, updating its artists, because creating a figure per
    frame costs far more than redrawing one."""

    def __init__(self, spacing: float, num_nodes: int, dpi: int = 100):
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        self.plt = plt
        self.spacing = spacing
        self.num_nodes = num_nodes
        self.fig, (self.ax_img, self.ax_top) = plt.subplots(
            1, 2, figsize=(8.0, 3.6), dpi=dpi, gridspec_kw={"width_ratios": [1.33, 1.0]}
        )

    def render(self, frame: np.ndarray, mask: np.ndarray | None, cmd: Command, index: int) -> np.ndarray:
        ax_img, ax = self.ax_img, self.ax_top
        ax_img.clear()
        ax.clear()
        ax_img.imshow(mask_overlay(frame, mask))
        ax_img.set_axis_off()
        ax_img.set_title("camera (4:3 crop); red tint = not traversable", fontsize=8)
        ax_img.text(
            0.01,
            0.99,
            status_text(cmd, index, self.num_nodes),
            transform=ax_img.transAxes,
            va="top",
            ha="left",
            fontsize=7.5,
            family="monospace",
            color="white",
            bbox={"facecolor": "black", "alpha": 0.6, "pad": 2, "edgecolor": "none"},
        )
        if cmd.main_chunk is not None:
            _top_down(ax, cmd.main_chunk, color="tab:blue", ls="--", marker=".", lw=1.2, label="main")
        if cmd.seg_chunk is not None:
            _top_down(ax, cmd.seg_chunk, color="tab:orange", ls=":", marker=".", lw=1.2, label="seg-only")
        if cmd.chunk is not None:
            _top_down(ax, cmd.chunk, color="tab:green", marker="o", ms=3, lw=1.8, label="blended")
        if cmd.waypoint is not None:
            ax.plot(
                [-cmd.waypoint[1]],
                [cmd.waypoint[0]],
                marker="*",
                ms=12,
                color="tab:red",
                ls="none",
                label="to PD",
            )
        if cmd.v > 0 or cmd.w != 0:
            arc = integrate_commands([replace(cmd, timestamp=t) for t in np.linspace(0.0, 1.0, 11)])
            ax.plot(-arc[:, 1], arc[:, 0], color="0.4", lw=1.0, ls="-.", label="(v, w) for 1 s")
        ax.plot([0], [0], marker="^", ms=9, color="black", ls="none")
        extent = _view_extent(cmd, self.spacing)
        ax.set_xlim(-extent, extent)
        ax.set_ylim(-0.25 * extent, extent)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("y (m, left <)", fontsize=8)
        ax.set_ylabel("x (m, forward)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_xticks(
            ax.get_xticks(), [f"{round(-t, 6) + 0.0:g}" for t in ax.get_xticks()]
        )  # +y is drawn to the left
        ax.set_xlim(-extent, extent)
        title = "waypoints (robot frame)" if cmd.chunk is not None else "no prediction"
        ax.set_title(title, fontsize=8)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower right")
        self.fig.tight_layout()
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        self.plt.close(self.fig)


def integrate_commands(commands: Sequence[Command], start_pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Poses (T, 3) reached by executing each command until the next one's timestamp (unicycle arcs)."""
    poses = [np.asarray(start_pose, dtype=np.float64)]
    for cmd, nxt in zip(commands[:-1], commands[1:]):
        x, y, yaw = poses[-1]
        dt = max(0.0, nxt.timestamp - cmd.timestamp)
        if abs(cmd.w) < 1e-9:
            x, y = x + cmd.v * dt * math.cos(yaw), y + cmd.v * dt * math.sin(yaw)
        else:
            r = cmd.v / cmd.w
            x += r * (math.sin(yaw + cmd.w * dt) - math.sin(yaw))
            y -= r * (math.cos(yaw + cmd.w * dt) - math.cos(yaw))
        poses.append(np.array([x, y, yaw + cmd.w * dt]))
    return np.stack(poses)


def to_world(pose: np.ndarray, local_xy: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return pose[:2] + np.stack(
        [c * local_xy[:, 0] - s * local_xy[:, 1], s * local_xy[:, 0] + c * local_xy[:, 1]], axis=1
    )


def draw_path(path_file: Path, commands: Sequence[Command], poses: np.ndarray | None, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    recorded = poses is not None
    track = np.asarray(poses, dtype=np.float64) if recorded else integrate_commands(commands)
    fig, ax = plt.subplots(figsize=(5.5, 5.0), dpi=100)
    ax.plot(
        track[:, 0],
        track[:, 1],
        color="0.5",
        lw=1.5,
        label="recorded path" if recorded else "integrated (v, w)",
    )
    for pose, cmd in zip(track, commands):
        if cmd.stepped and cmd.chunk is not None:
            pts = to_world(pose, np.concatenate([np.zeros((1, 2)), cmd.chunk[:, :2]]))
            ax.plot(pts[:, 0], pts[:, 1], color="tab:green", lw=0.8, alpha=0.6)
            wp = to_world(pose, cmd.waypoint[None, :2])[0]
            ax.plot(wp[0], wp[1], marker=".", color="tab:red", ms=4)
    gammas = np.array([np.nan if c.gamma is None else c.gamma for c in commands])
    stopped = np.array([c.stopped for c in commands])
    sc = ax.scatter(
        track[:, 0], track[:, 1], c=np.nan_to_num(gammas), cmap=GAMMA_CMAP, vmin=0.0, vmax=0.3, s=14, zorder=3
    )
    if stopped.any():
        ax.scatter(
            track[stopped, 0],
            track[stopped, 1],
            marker="x",
            color="tab:red",
            s=30,
            zorder=4,
            label="stop command",
        )
    ax.plot(*track[0, :2], marker="o", color="black", ms=7, ls="none", label="start")
    ax.plot(*track[-1, :2], marker="s", color="black", ms=7, ls="none", label="end")
    ax.plot([], [], color="tab:green", label="blended waypoints / step")
    ax.plot([], [], marker=".", color="tab:red", ls="none", label="waypoint sent to PD")
    fig.colorbar(sc, ax=ax, label="gamma", fraction=0.046)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path_file)
    plt.close(fig)
    return path_file


def write_video(path: Path, images: Sequence[np.ndarray], fps: float) -> Path:
    import cv2

    height, width = images[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (width, height))
    if not writer.isOpened():
        raise RuntimeError(f"OpenCV cannot write '{path}' with the mp4v codec")
    for img in images:
        writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    writer.release()
    return path
