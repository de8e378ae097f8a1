"""CARE-style correction (Kim et al.: *collision avoidance via repulsive estimation*), re-implemented
from the algorithm as the CARE paper describes it (its §3).

CARE puts an artificial potential field (APF) behind a navigation policy:

1. **Depth -> camera-frame points.** CARE runs UniDepthV2 on the camera image; here the depth is the
   simulator's exact range image (so CARE gets a perfect depth sensor; its depth-estimation errors
   are not modelled). Points are expressed in CARE's camera frame (X right, Y down, Z forward).
2. **Filter.** ``0 < Z <= proximity_threshold`` and ``Y >= -0.05`` (no higher than 5 cm above the
   optical centre). CARE's filter alone keeps the floor (UniDepth's floor is noisy and CARE's code
   relies on that filter only); exact simulated floor points would form a wall of obstacles at the
   near edge of the visible floor, so floor hits (height < ``ground_clearance`` = 5 cm) are dropped
   as well. This is the one deliberate deviation.
3. **Top-down obstacle set.** ``Z' = max(Z - safety_margin, 1e-3)``; a 400 x 400 px top view of
   ``proximity_threshold`` metres (so +-threshold/2 m laterally) is sampled every 5 px and each
   sample keeps its nearest point; obstacles in the robot frame are ``(x = Z', y = -X)`` (CARE
   measures them from the camera, not the robot centre). CARE samples the single top-view pixel
   column at each 5 px step, which a dense 640 x 360 depth image fills; at the policy's 85 x 64 most
   of those columns would get no ray at all, so here each sample is the whole 5 px bin (80 bins).
4. **Repulsion** at each waypoint p: ``F = sum over obstacles with 1e-6 < |p - o| <= 1 m of
   (p - o) / |p - o|^4``.
5. **Correction.** The waypoint with the largest |F| gives ``angle = clip(atan2(F_y, F_x), -pi/4,
   pi/4)``; the whole trajectory (positions and headings) is rotated by it about the robot.

The corrected waypoint then goes to the same PD controller as every other method here (CARE's own
turn-in-place controller variant is not used), so rows differ only in what produced the waypoint.
Parameters per robot (``safety_margin``, ``proximity_threshold``) are CARE's navigation values.
For LoCoBot's fisheye CARE applies a pinhole model to the distorted image; the simulator's points are
exact for every camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_safernav.sim.world.camera import CameraModel

TOP_VIEW_PX = 400
SAMPLING_STEP_PX = 5
INFLUENCE_RANGE_M = 1.0
VERTICAL_THRESHOLD_M = 0.05
MAX_ROTATION = np.pi / 4


@dataclass(frozen=True)
class CareParams:
    safety_margin: float  # m subtracted from each point's forward depth (negative: pushes points away)
    proximity_threshold: float  # m: points farther ahead are ignored; also the top view's extent
    influence_range: float = INFLUENCE_RANGE_M
    ground_clearance: float = 0.05  # m: hits lower than this are floor (see the module docstring)


# CARE's navigate_care.py values per robot.
CARE_PARAMS = {
    "locobot": CareParams(safety_margin=0.05, proximity_threshold=1.0),
    "robomaster": CareParams(safety_margin=-0.1, proximity_threshold=1.0),
    "turtlebot4": CareParams(safety_margin=0.2, proximity_threshold=1.2),
}


def camera_frame_points(depth: np.ndarray, camera: CameraModel) -> np.ndarray:
    """(P, 3) points (X right, Y down, Z forward) relative to the optical centre, from a range
    image (H, W) [m]; pixels that hit nothing are dropped. The camera is assumed level (CARE's
    cameras are; ours have pitch 0)."""
    rays = camera.ray_directions(*depth.shape)  # robot frame: x forward, y left, z up
    finite = np.isfinite(depth)
    offsets = rays[finite] * depth[finite][:, None]
    return np.stack([-offsets[:, 1], -offsets[:, 2], offsets[:, 0]], axis=1)


def obstacle_points(depth: np.ndarray, camera: CameraModel, params: CareParams) -> np.ndarray:
    """CARE's top-down obstacle set (M, 2) in the robot frame (x forward, y left) [m]."""
    points = camera_frame_points(depth, camera)
    height_above_floor = camera.height_m - points[:, 1]
    keep = (
        (points[:, 2] > 0)
        & (points[:, 2] <= params.proximity_threshold)
        & (points[:, 1] >= -VERTICAL_THRESHOLD_M)
    )
    keep &= height_above_floor >= params.ground_clearance
    lateral, forward = points[keep, 0], np.maximum(points[keep, 2] - params.safety_margin, 1e-3)
    resolution = TOP_VIEW_PX / params.proximity_threshold  # px per metre
    column = (TOP_VIEW_PX // 2 + lateral * resolution).astype(np.int32)
    row = (TOP_VIEW_PX - forward * resolution).astype(np.int32)
    inside = (column >= 0) & (column < TOP_VIEW_PX) & (row >= 0) & (row < TOP_VIEW_PX)
    bins, lateral, forward = column[inside] // SAMPLING_STEP_PX, lateral[inside], forward[inside]
    if len(bins) == 0:
        return np.zeros((0, 2))
    # the nearest point of each bin: sort by (bin, forward), keep each bin's first
    order = np.lexsort((forward, bins))
    first = np.concatenate([[True], np.diff(bins[order]) != 0])
    nearest = order[first]
    return np.stack([forward[nearest], -lateral[nearest]], axis=1)


def repulsive_forces(
    points: np.ndarray, obstacles: np.ndarray, influence_range: float = INFLUENCE_RANGE_M
) -> np.ndarray:
    """(K, 2) APF force at each of K points: sum of (p - o) / |p - o|^4 over obstacles within range."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(obstacles) == 0:
        return np.zeros_like(points)
    delta = points[:, None, :] - np.asarray(obstacles, dtype=np.float64)[None]
    distance = np.linalg.norm(delta, axis=-1)
    active = (distance > 1e-6) & (distance <= influence_range)
    weight = np.where(active, 1.0 / np.maximum(distance, 1e-6) ** 4, 0.0)
    return np.sum(weight[..., None] * delta, axis=1)


def correction_angle(
    waypoints: np.ndarray, obstacles: np.ndarray, influence_range: float = INFLUENCE_RANGE_M
) -> float:
    """CARE's rotation [rad]: direction of the strongest force over the waypoints, clipped to +-pi/4;
    0 when no obstacle is within range of any waypoint."""
    forces = repulsive_forces(np.asarray(waypoints)[:, :2], obstacles, influence_range)
    magnitudes = np.linalg.norm(forces, axis=1)
    if magnitudes.max(initial=0.0) <= 0.0:
        return 0.0
    strongest = forces[int(np.argmax(magnitudes))]
    return float(np.clip(np.arctan2(strongest[1], strongest[0]), -MAX_ROTATION, MAX_ROTATION))


def rotate_waypoints(waypoints: np.ndarray, angle: float) -> np.ndarray:
    """(H, 4) waypoints (x, y, cos, sin) rotated by ``angle`` about the robot: positions and headings."""
    waypoints = np.array(waypoints, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s], [s, c]])
    waypoints[:, :2] = waypoints[:, :2] @ rotation.T
    if waypoints.shape[1] == 4:
        waypoints[:, 2:4] = waypoints[:, 2:4] @ rotation.T  # (cos, sin) of yaw + angle
    return waypoints


def care_correct(
    waypoints: np.ndarray, depth: np.ndarray, camera: CameraModel, params: CareParams
) -> tuple[np.ndarray, float, int]:
    """(corrected waypoints, rotation angle, number of obstacle points) for one step."""
    obstacles = obstacle_points(depth, camera, params)
    angle = correction_angle(waypoints, obstacles, params.influence_range)
    return rotate_waypoints(waypoints, angle), angle, len(obstacles)
