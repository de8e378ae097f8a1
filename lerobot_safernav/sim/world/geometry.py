"""2-D geometry on oriented rectangles, shared by the collision model and the planner.

Everything here works on arrays: one query rectangle (the robot footprint) against N boxes, or
M points against one box, so the per-step cost is a handful of numpy operations however many
walls and obstacles a corridor has. Conventions: world frame x, y in metres, yaw counter-clockwise
from +x in radians; a rectangle is (centre (2,), half extents (2,) along its own x/y axes, yaw).
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(angle):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def rect_axes(yaws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit x and y axes, (..., 2) each, of rectangles with the given yaws."""
    yaws = np.asarray(yaws, dtype=np.float64)
    cos, sin = np.cos(yaws), np.sin(yaws)
    return np.stack([cos, sin], axis=-1), np.stack([-sin, cos], axis=-1)


def rect_corners(centers: np.ndarray, halves: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """Corners (N, 4, 2) of N oriented rectangles, counter-clockwise from (+x, +y)."""
    centers = np.atleast_2d(np.asarray(centers, dtype=np.float64))
    halves = np.atleast_2d(np.asarray(halves, dtype=np.float64))
    axis_x, axis_y = rect_axes(np.atleast_1d(yaws))
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)
    offsets = (signs[None, :, 0:1] * halves[:, None, 0:1]) * axis_x[:, None, :] + (
        signs[None, :, 1:2] * halves[:, None, 1:2]
    ) * axis_y[:, None, :]
    return centers[:, None, :] + offsets


def rect_separation(
    center: np.ndarray,
    half: np.ndarray,
    yaw: float,
    centers: np.ndarray,
    halves: np.ndarray,
    yaws: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Separating-axis test of one rectangle against N rectangles.

    Returns ``(separation (N,), normal (N, 2))``: the largest gap over the four candidate axes
    (the query's two axes and box n's two axes; negative = the rectangles overlap, and then
    ``-separation`` is the penetration depth along ``normal``), and the unit axis of that gap
    pointing from box n towards the query rectangle, so moving the query by
    ``-separation * normal`` separates the pair (the minimum translation). The separation is a
    lower bound of the Euclidean distance (exact for face contacts).
    """
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    halves = np.asarray(halves, dtype=np.float64).reshape(-1, 2)
    yaws = np.asarray(yaws, dtype=np.float64).reshape(-1)
    ca, sa = np.cos(yaw), np.sin(yaw)
    cb, sb = np.cos(yaws), np.sin(yaws)
    # |cos| and |sin| of the relative yaw give all the axis-to-axis dot products.
    abs_cos = np.abs(cb * ca + sb * sa)
    abs_sin = np.abs(sb * ca - cb * sa)
    dx, dy = center[0] - centers[:, 0], center[1] - centers[:, 1]  # box -> query
    ha0, ha1 = float(half[0]), float(half[1])
    hb0, hb1 = halves[:, 0], halves[:, 1]
    proj = np.stack(
        [dx * ca + dy * sa, -dx * sa + dy * ca, dx * cb + dy * sb, -dx * sb + dy * cb], axis=1
    )  # (N, 4) centre offset along each candidate axis
    radii = np.stack(
        [
            ha0 + hb0 * abs_cos + hb1 * abs_sin,
            ha1 + hb0 * abs_sin + hb1 * abs_cos,
            hb0 + ha0 * abs_cos + ha1 * abs_sin,
            hb1 + ha0 * abs_sin + ha1 * abs_cos,
        ],
        axis=1,
    )
    gaps = np.abs(proj) - radii
    best = np.argmax(gaps, axis=1)
    rows = np.arange(len(centers))
    separation = gaps[rows, best]
    axis_x = np.stack([np.full_like(cb, ca), np.full_like(cb, -sa), cb, -sb], axis=1)[rows, best]
    axis_y = np.stack([np.full_like(cb, sa), np.full_like(cb, ca), sb, cb], axis=1)[rows, best]
    sign = np.where(proj[rows, best] >= 0.0, 1.0, -1.0)
    return separation, np.stack([axis_x * sign, axis_y * sign], axis=1)


def rect_gap(
    center, half, yaw: float, centers: np.ndarray, halves: np.ndarray, yaws: np.ndarray
) -> np.ndarray:
    """Only the separation (N,) of :func:`rect_separation` (no normals): the cheap test used in
    the robot's inner loop. Negative = overlapping."""
    ca, sa = math.cos(yaw), math.sin(yaw)
    cb, sb = np.cos(yaws), np.sin(yaws)
    abs_cos = np.abs(cb * ca + sb * sa)
    abs_sin = np.abs(sb * ca - cb * sa)
    dx, dy = center[0] - centers[:, 0], center[1] - centers[:, 1]
    ha0, ha1 = float(half[0]), float(half[1])
    hb0, hb1 = halves[:, 0], halves[:, 1]
    gap = np.abs(dx * ca + dy * sa) - (ha0 + hb0 * abs_cos + hb1 * abs_sin)
    gap = np.maximum(gap, np.abs(dy * ca - dx * sa) - (ha1 + hb0 * abs_sin + hb1 * abs_cos))
    gap = np.maximum(gap, np.abs(dx * cb + dy * sb) - (hb0 + ha0 * abs_cos + ha1 * abs_sin))
    return np.maximum(gap, np.abs(dy * cb - dx * sb) - (hb1 + ha0 * abs_sin + ha1 * abs_cos))


def points_to_rect_distance(
    points: np.ndarray, center: np.ndarray, half: np.ndarray, yaw: float
) -> np.ndarray:
    """Euclidean distance (M,) from M points to an oriented rectangle; 0 inside it."""
    points = np.asarray(points, dtype=np.float64)
    cos, sin = np.cos(yaw), np.sin(yaw)
    rel = points - np.asarray(center, dtype=np.float64)
    local_x = cos * rel[..., 0] + sin * rel[..., 1]
    local_y = -sin * rel[..., 0] + cos * rel[..., 1]
    out_x = np.maximum(np.abs(local_x) - half[0], 0.0)
    out_y = np.maximum(np.abs(local_y) - half[1], 0.0)
    return np.hypot(out_x, out_y)


def nearest_point_on_rect(point: np.ndarray, center: np.ndarray, half: np.ndarray, yaw: float) -> np.ndarray:
    """The point (2,) of an oriented rectangle, boundary or inside, nearest ``point`` (2,): its
    distance is ``points_to_rect_distance``'s."""
    axis_x, axis_y = rect_axes(yaw)
    rel = np.asarray(point, dtype=np.float64) - np.asarray(center, dtype=np.float64)
    local = np.clip(np.array([rel @ axis_x, rel @ axis_y]), -np.asarray(half), np.asarray(half))
    return np.asarray(center, dtype=np.float64) + local[0] * axis_x + local[1] * axis_y


def nearest_box(points: np.ndarray, boxes) -> np.ndarray:
    """Index (M,) of the box nearest each of M points (M, 2), by its footprint (the world's boxes:
    ``center``, ``half_size``, ``yaw``; ties go to the first)."""
    distances = np.stack(
        [points_to_rect_distance(points, b.center[:2], b.half_size[:2], b.yaw) for b in boxes]
    )
    return distances.argmin(axis=0)


def polyline_arclengths(polyline: np.ndarray) -> np.ndarray:
    """Cumulative arc length (K,) at each vertex of a (K, 2) polyline, starting at 0."""
    polyline = np.asarray(polyline, dtype=np.float64)
    steps = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def point_at_arclength(polyline: np.ndarray, s) -> tuple[np.ndarray, np.ndarray]:
    """Point(s) (..., 2) and unit tangent heading(s) (...,) [rad] at arc length ``s`` along a polyline
    (clamped to its ends)."""
    polyline = np.asarray(polyline, dtype=np.float64)
    arcs = polyline_arclengths(polyline)
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, arcs[-1])
    seg = np.clip(np.searchsorted(arcs, s, side="right") - 1, 0, len(polyline) - 2)
    seg_len = np.maximum(arcs[seg + 1] - arcs[seg], 1e-12)
    frac = (s - arcs[seg]) / seg_len
    start, end = polyline[seg], polyline[seg + 1]
    points = start + (end - start) * frac[..., None]
    direction = end - start
    return points, np.arctan2(direction[..., 1], direction[..., 0])


def project_to_polyline(polyline: np.ndarray, point: np.ndarray) -> tuple[float, float]:
    """Arc length of the closest point on a polyline to ``point`` and the signed lateral offset
    (positive = left of the direction of travel)."""
    polyline = np.asarray(polyline, dtype=np.float64)
    point = np.asarray(point, dtype=np.float64)
    arcs = polyline_arclengths(polyline)
    start, end = polyline[:-1], polyline[1:]
    direction = end - start
    seg_len2 = np.maximum(np.sum(direction**2, axis=1), 1e-12)
    frac = np.clip(np.sum((point - start) * direction, axis=1) / seg_len2, 0.0, 1.0)
    closest = start + direction * frac[:, None]
    dist = np.linalg.norm(point - closest, axis=1)
    seg = int(np.argmin(dist))
    rel = point - closest[seg]
    cross = direction[seg, 0] * rel[1] - direction[seg, 1] * rel[0]
    lateral = float(np.sign(cross) * dist[seg])
    return float(arcs[seg] + frac[seg] * np.sqrt(seg_len2[seg])), lateral
