"""Topological navigation and ViNT's PD controller, as pure functions (no model, no ROS).

The deployment runtime (``lerobot_safernav.deploy``) and the simulator's closed-loop runner share
this module, so a policy is driven the same way on a robot and in simulation. Everything follows
ViNT's deployment code (``deployment/src/navigate.py`` and ``pd_controller.py`` of
visualnav-transformer, non-NoMaD branch), re-implemented here:

* :func:`candidate_window` / :func:`localize_and_choose`: the topomap nodes around the current
  localization are scored by the policy's temporal distance; the closest node (or the next one
  once it is within ``close_threshold`` steps) gives the waypoint to follow and the new
  localization. The goal is reached when the localization reaches the goal node.
* :func:`pd_controller`: one waypoint ``(x, y, cos, sin)`` in the robot frame -> ``(v, w)``.
* :class:`Topomap`: the goal images, from a ViNT topomap folder (``0.png, 1.png, ...``) or from a
  recorded episode (every k-th frame).

Defaults are ViNT's / CARE's / the paper's: waypoint index 2, close threshold 3 steps, radius 4
nodes, 0.2 m/s and 0.8 rad/s (the paper uses these limits on all robots; ViNT's robot.yaml has
0.4 rad/s, CARE's 0.8), a 4 Hz frame rate (DT = 0.25 s) and a 1 s waypoint timeout.

Units: our policies output METRIC waypoints (metres). ViNT's navigate.py instead receives
normalized waypoints and rescales them with ``chosen_waypoint[:2] *= MAX_V / RATE`` (0.2 / 4 =
0.05 m per unit) before publishing; that rescaling must not be applied here.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

# How a policy is driven is defined with the policy configs that save it (they must not import deploy)
from lerobot_safernav.policies.driving import (  # noqa: F401 (re-exported)
    DEFAULT_CLOSE_THRESHOLD,
    DEFAULT_RADIUS,
    DEFAULT_WAYPOINT_INDEX,
    DrivingSettings,
    driving_settings,
)

DEFAULT_MAX_V = 0.2  # m/s (paper: all robots; ViNT robot.yaml max_v)
DEFAULT_MAX_W = 0.8  # rad/s (paper: all robots; CARE robot.yaml max_w)
DEFAULT_FRAME_RATE_HZ = 4.0  # robot.yaml frame_rate; the training data's rate
DEFAULT_DT = 1.0 / DEFAULT_FRAME_RATE_HZ  # pd_controller.py DT = 1 / frame_rate
DEFAULT_WAYPOINT_TIMEOUT_S = 1.0  # pd_controller.py WAYPOINT_TIMEOUT
EPS = 1e-8  # pd_controller.py EPS


def clip_angle(theta: float) -> float:
    """Wrap an angle to [-pi, pi) (ViNT's ``utils.clip_angle``: pi maps to -pi)."""
    return (float(theta) + math.pi) % (2.0 * math.pi) - math.pi


def pd_controller(
    waypoint: Sequence[float] | np.ndarray,
    *,
    dt: float = DEFAULT_DT,
    max_v: float = DEFAULT_MAX_V,
    max_w: float = DEFAULT_MAX_W,
) -> tuple[float, float]:
    """ViNT's PD controller: a robot-frame waypoint (x, y[, cos, sin]) in metres -> (v m/s, w rad/s).

    * waypoint at the robot (|dx|, |dy| < EPS) with a heading: turn in place towards the heading,
      ``w = clip_angle(atan2(sin, cos)) / dt``;
    * straight sideways (|dx| < EPS): turn in place, ``w = sign(dy) * pi / (2 dt)``;
    * otherwise ``v = dx / dt``, ``w = arctan(dy / dx) / dt``.

    Then ``v`` is clipped to [0, max_v] (the robot never reverses: a waypoint behind it gives
    v = 0) and ``w`` to [-max_w, max_w].
    """
    wp = np.asarray(waypoint, dtype=np.float64).reshape(-1)
    if wp.shape[0] not in (2, 4):
        raise ValueError(f"waypoint must be (x, y) or (x, y, cos, sin), got {wp.shape[0]} values")
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt}")
    if not np.isfinite(wp).all():
        raise ValueError(f"waypoint {wp.tolist()} is not finite")
    dx, dy = float(wp[0]), float(wp[1])
    if wp.shape[0] == 4 and abs(dx) < EPS and abs(dy) < EPS:
        v = 0.0
        w = clip_angle(math.atan2(float(wp[3]), float(wp[2]))) / dt
    elif abs(dx) < EPS:
        v = 0.0
        w = float(np.sign(dy)) * math.pi / (2.0 * dt)
    else:
        v = dx / dt
        w = math.atan(dy / dx) / dt
    return float(np.clip(v, 0.0, max_v)), float(np.clip(w, -max_w, max_w))


def resolve_goal_node(goal_node: int, num_nodes: int) -> int:
    """navigate.py ``--goal-node``: -1 (default) is the last node; other values must exist."""
    if num_nodes < 1:
        raise ValueError("the topomap has no nodes")
    if goal_node == -1:
        return num_nodes - 1
    if not 0 <= goal_node < num_nodes:
        raise ValueError(f"goal node {goal_node} is outside the topomap's nodes 0..{num_nodes - 1}")
    return goal_node


def candidate_window(closest_node: int, radius: int, goal_node: int) -> range:
    """Topomap nodes scored at one step: start = max(closest - radius, 0) up to and including
    end = min(closest + radius + 1, goal) (navigate.py: ``topomap[start : end + 1]``)."""
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    start = max(closest_node - radius, 0)
    end = min(closest_node + radius + 1, goal_node)
    return range(start, end + 1)


class Localization(NamedTuple):
    waypoint: np.ndarray  # (4,) the waypoint to follow, as given (metres for our policies)
    closest_node: int  # the new localization in the topomap
    reached_goal: bool  # closest_node == goal_node


def chosen_candidate(distances: Sequence[float] | np.ndarray, close_threshold: float) -> tuple[int, int]:
    """(index of the candidate whose waypoints are followed, index of the new localization), both
    relative to the window start: the closest candidate, or the next one (capped at the window's
    last) once the closest is within ``close_threshold``."""
    dist = np.asarray(distances, dtype=np.float64).reshape(-1)
    if dist.size == 0:
        raise ValueError("no candidate distances")
    nearest = int(np.argmin(dist))
    if dist[nearest] > close_threshold:
        return nearest, nearest
    return min(nearest + 1, dist.size - 1), nearest + 1


def localize_and_choose(
    distances: Sequence[float] | np.ndarray,
    waypoints: np.ndarray,
    closest_node: int,
    start: int,
    goal_node: int,
    close_threshold: float = DEFAULT_CLOSE_THRESHOLD,
    waypoint_index: int = DEFAULT_WAYPOINT_INDEX,
) -> Localization:
    """ViNT's localization over the candidate window (navigate.py, non-NoMaD branch).

    ``distances`` (N,) and ``waypoints`` (N, H, 4) are the policy's outputs for the window's nodes
    ``start .. start + N - 1``. ``closest_node`` is the previous localization (unused by the rule
    itself, checked to lie in the window). If the nearest node is farther than
    ``close_threshold``, follow its waypoint and localize there; otherwise follow the next node's
    waypoint and localize at the next node (capped at the goal).
    """
    dist = np.asarray(distances, dtype=np.float64).reshape(-1)
    wps = np.asarray(waypoints)
    if wps.ndim != 3 or wps.shape[0] != dist.size:
        raise ValueError(f"waypoints must be (N, H, 4) with N = {dist.size} candidates, got {wps.shape}")
    if not 0 <= waypoint_index < wps.shape[1]:
        raise ValueError(f"waypoint index {waypoint_index} is outside the {wps.shape[1]} predicted waypoints")
    if not start <= closest_node < start + dist.size:
        raise ValueError(
            f"closest node {closest_node} is outside the candidate window {start}..{start + dist.size - 1}"
        )
    followed, localized = chosen_candidate(dist, close_threshold)
    new_closest = min(start + localized, goal_node)
    return Localization(np.array(wps[followed, waypoint_index]), new_closest, new_closest == goal_node)


def _integer_stem(path: Path) -> int | None:
    match = re.fullmatch(r"(\d+)", path.stem)
    return int(match.group(1)) if match else None


def load_rgb(path: str | Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB."""
    from PIL import Image

    with Image.open(path) as img:
        return np.asarray(img.convert("RGB"))


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def integer_named_images(folder: str | Path) -> list[Path]:
    """Image files named ``<integer>.<png|jpg|jpeg>`` in ``folder``, sorted by that integer (as
    navigate.py sorts the topomap: ``int(name.split(".")[0])``, so 10.png follows 9.png)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"image folder '{folder}' does not exist")
    files = [
        p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and _integer_stem(p) is not None
    ]
    if not files:
        raise FileNotFoundError(f"'{folder}' has no images named <integer>.png/.jpg (e.g. 0.png, 1.png, ...)")
    files.sort(key=_integer_stem)
    return files


def topomap_node_indices(
    times_s: Sequence[float] | np.ndarray,
    positions: np.ndarray | None = None,
    *,
    every_s: float | None = None,
    every_m: float | None = None,
    include_last: bool = True,
) -> list[int]:
    """The frames of a traversal that become topomap nodes: the first, then each frame ``every_s``
    seconds (ViNT's ``create_topomap.py`` keeps one per second of playback) or ``every_m`` metres of
    travelled path (``positions``, (T, 2)) after the previous node; plus the last frame with
    ``include_last``, so the map ends where the traversal ended."""
    if (every_s is None) == (every_m is None):
        raise ValueError("give exactly one of every_s (seconds) or every_m (metres)")
    spacing = every_s if every_s is not None else every_m
    if not spacing > 0:
        raise ValueError(f"the node spacing must be > 0, got {spacing}")
    times = np.asarray(times_s, dtype=np.float64)
    if len(times) == 0:
        raise ValueError("no frames to build a topomap from")
    if every_s is not None:
        along = times
    else:
        if positions is None or len(positions) != len(times):
            raise ValueError("a node spacing in metres needs a (T, 2) position per frame (odometry)")
        steps = np.linalg.norm(np.diff(np.asarray(positions, dtype=np.float64)[:, :2], axis=0), axis=1)
        along = np.concatenate([[0.0], np.cumsum(steps)])
    nodes = [0]
    for i in range(1, len(along)):
        # a small tolerance so frames on an exact grid (0.25 s steps, 1 s spacing) are not skipped
        if along[i] - along[nodes[-1]] >= spacing - 1e-9:
            nodes.append(i)
    if include_last and nodes[-1] != len(along) - 1:
        nodes.append(len(along) - 1)
    return nodes


@dataclass
class Topomap:
    """The goal images of a topological map, node 0 first, each (H, W, 3) uint8 RGB as recorded
    (the runtime crops and resizes them like live frames)."""

    images: list[np.ndarray]

    def __post_init__(self) -> None:
        if not self.images:
            raise ValueError("a topomap needs at least one node image")
        for i, img in enumerate(self.images):
            img = np.asarray(img)
            if img.ndim != 3 or img.shape[-1] != 3 or img.dtype != np.uint8:
                raise ValueError(f"topomap node {i} must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, node: int) -> np.ndarray:
        return self.images[node]

    @classmethod
    def from_folder(cls, folder: str | Path) -> Topomap:
        """A ViNT topomap folder (``create_topomap.py`` writes ``0.png, 1.png, ...``)."""
        return cls([load_rgb(p) for p in integer_named_images(folder)])

    @classmethod
    def from_frames(
        cls, frames: Sequence[np.ndarray], every: int = 1, *, include_last: bool = True
    ) -> Topomap:
        """Every ``every``-th frame of a recorded traversal (0, k, 2k, ...), plus the last frame so the
        map ends where the recording ended."""
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        if len(frames) == 0:
            raise ValueError("no frames to build a topomap from")
        indices = list(range(0, len(frames), every))
        if include_last and indices[-1] != len(frames) - 1:
            indices.append(len(frames) - 1)
        return cls([np.asarray(frames[i]) for i in indices])

    def save(self, folder: str | Path) -> Path:
        """Write the nodes as ``<folder>/<i>.png`` (ViNT's topomap layout)."""
        from PIL import Image

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        for i, img in enumerate(self.images):
            Image.fromarray(np.asarray(img)).save(folder / f"{i}.png")
        return folder
