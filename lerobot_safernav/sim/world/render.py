"""Headless numpy raycaster: RGB, traversability mask, depth and object ids from a :class:`World`.

Why our own raycaster and not an OpenGL renderer:

* **Exact masks by construction.** Each pixel's ray is intersected analytically with the floor
  plane and every box; the mask is True exactly where the floor is the first hit. Nothing is
  thresholded from a depth buffer, nothing is blurred by multisampling, so tests can check masks
  against projective geometry pixel by pixel.
* **Deterministic on any CPU, no GL/EGL/X.** Pure numpy: the same scene gives the same bytes on a
  laptop, in CI and on a cluster node, and there is no driver to install.
* **Fast enough.** One ray per pixel; each box is slab-tested (vectorized) only against the image
  rectangle that can see it (:func:`cast_boxes_windowed`, a z-buffer over boxes), so a frame at the
  policies' small input costs far less than the policy's forward pass on the same CPU and rendering
  does not limit a closed-loop trial (``bench/bench_sim.py`` prints the frame rate per camera).
  :func:`cast_boxes` is the brute-force (boxes x pixels) reference the tests compare it with.

Outputs, per frame (:class:`Frame`):

* ``rgb`` (H, W, 3) uint8: base colour x texture pattern x (ambient + diffuse Lambert) x distance
  fall-off; the ceiling (or the sky colour if the world has none) where no box is hit above the
  horizon;
* ``traversable`` (H, W) bool: the first surface hit is the floor;
* ``depth`` (H, W) float32 metres: **range along the ray** (Euclidean distance from the optical
  centre to the hit point; the quantity is defined for every pixel of the 170 degree fisheye, whose
  corner rays look backwards). ``inf`` where nothing is hit (sky). Multiply by
  :meth:`CameraModel.off_axis_cosines` for the optical-axis (z-buffer) depth of a pinhole camera;
* ``object_id`` (H, W) int32: 0 floor, -1 sky/ceiling, else the id of the box hit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import CameraModel, get_robot
from .scene import (
    FLOOR_ID,
    KIND_WALL,
    PATTERN_BANDS,
    PATTERN_CHECKER,
    PATTERN_DIAGONAL,
    PATTERN_DOTS,
    PATTERN_NOISE,
    PATTERN_PLAIN,
    PATTERN_STRIPES,
    PATTERN_TILES,
    SKY_ID,
    BoxArrays,
    World,
)

_EPS = 1e-6  # hits closer than this along a ray are ignored (the ray's own origin)


@dataclass
class Frame:
    """One rendered camera frame (see the module docstring for units)."""

    rgb: np.ndarray  # (H, W, 3) uint8
    traversable: np.ndarray  # (H, W) bool
    depth: np.ndarray  # (H, W) float32, range along the ray [m]
    object_id: np.ndarray  # (H, W) int32


def camera_pose(camera: CameraModel, pose) -> tuple[np.ndarray, float]:
    """World position (3,) of the optical centre and the camera yaw for a robot pose (x, y, yaw)."""
    x, y, yaw = (float(p) for p in pose)
    origin = np.array(
        [x + camera.x_offset_m * np.cos(yaw), y + camera.x_offset_m * np.sin(yaw), camera.height_m]
    )
    return origin, yaw


def rotate_rays_to_world(robot_rays: np.ndarray, yaw: float) -> np.ndarray:
    """Rotate (..., 3) robot-frame rays about z by the robot's yaw."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty_like(robot_rays)
    out[..., 0] = c * robot_rays[..., 0] - s * robot_rays[..., 1]
    out[..., 1] = s * robot_rays[..., 0] + c * robot_rays[..., 1]
    out[..., 2] = robot_rays[..., 2]
    return out


def _safe_inverse(values: np.ndarray) -> np.ndarray:
    """1 / values with near-zero components replaced by a tiny number, so a ray parallel to a slab
    gets +-huge entry/exit parameters (inside the slab: always; outside: never) instead of NaN."""
    tiny = np.asarray(1e-9, dtype=values.dtype)
    return 1.0 / np.where(np.abs(values) < tiny, tiny, values)


def cast_boxes(
    origin: np.ndarray, dirs: np.ndarray, boxes: BoxArrays
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First hit of P rays from one origin against N oriented boxes (vectorized slab test).

    Returns ``(t (P,), box_index (P,), face_axis (P,))``: the ray parameter of the entry point
    (``inf`` if no box is hit; ``dirs`` unit => metres), the index into ``boxes`` (-1 if none) and the
    local axis (0: x faces, 1: y faces, 2: top/bottom) of the face the ray enters through.
    """
    num_rays = len(dirs)
    if len(boxes) == 0:
        return (
            np.full(num_rays, np.inf, dirs.dtype),
            np.full(num_rays, -1),
            np.zeros(num_rays, dtype=np.int64),
        )
    dtype = dirs.dtype
    cos, sin = np.cos(boxes.yaws).astype(dtype), np.sin(boxes.yaws).astype(dtype)
    rel = (origin[:2] - boxes.centers).astype(dtype)
    origin_x = cos * rel[:, 0] + sin * rel[:, 1]  # (N,) ray origin in each box's frame
    origin_y = -sin * rel[:, 0] + cos * rel[:, 1]
    dir_x = cos[:, None] * dirs[None, :, 0] + sin[:, None] * dirs[None, :, 1]  # (N, P)
    dir_y = -sin[:, None] * dirs[None, :, 0] + cos[:, None] * dirs[None, :, 1]
    half_x, half_y = boxes.halves[:, 0].astype(dtype), boxes.halves[:, 1].astype(dtype)

    def slab(lo: np.ndarray, hi: np.ndarray, inverse: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t_lo, t_hi = lo[:, None] * inverse, hi[:, None] * inverse
        return np.minimum(t_lo, t_hi), np.maximum(t_lo, t_hi)

    near_x, far_x = slab(-half_x - origin_x, half_x - origin_x, _safe_inverse(dir_x))
    near_y, far_y = slab(-half_y - origin_y, half_y - origin_y, _safe_inverse(dir_y))
    inv_z = _safe_inverse(dirs[:, 2])[None, :]
    near_z, far_z = slab(
        (boxes.bases - origin[2]).astype(dtype), (boxes.tops - origin[2]).astype(dtype), inv_z
    )
    near = np.maximum(np.maximum(near_x, near_y), near_z)
    far = np.minimum(np.minimum(far_x, far_y), far_z)
    t = np.where((near <= far) & (near > _EPS), near, np.inf)
    index = np.argmin(t, axis=0)
    rays = np.arange(num_rays)
    t_hit = t[index, rays]
    axis = np.where(
        near_x[index, rays] >= near[index, rays], 0, np.where(near_y[index, rays] >= near[index, rays], 1, 2)
    )
    index = np.where(np.isfinite(t_hit), index, -1)
    return t_hit, index, axis


def box_azimuth_intervals(boxes: BoxArrays, origin: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth interval [low, high] (N,) of each box's corners seen from ``origin``, relative to
    ``yaw``, in (-pi, pi]. A box seen from outside spans less than pi, so a spread larger than pi
    means the interval wraps through the back (+-pi); then low > high is returned."""
    from .geometry import rect_corners, wrap_angle

    corners = rect_corners(boxes.centers, boxes.halves, boxes.yaws) - origin[:2]
    azimuths = wrap_angle(np.arctan2(corners[..., 1], corners[..., 0]) - yaw)
    low, high = azimuths.min(axis=1), azimuths.max(axis=1)
    wraps = high - low > np.pi
    # Through the back: as angles in [0, 2 pi) the corners are contiguous, [low', high'], which is
    # [low', pi] U [-pi, high' - 2 pi] in (-pi, pi].
    shifted = np.mod(azimuths, 2 * np.pi)
    return np.where(wraps, shifted.min(axis=1), low), np.where(wraps, shifted.max(axis=1) - 2 * np.pi, high)


@dataclass
class RayBundle:
    """A camera's rays in the robot frame, laid out for :func:`cast_boxes_windowed`.

    Rotating about z (the robot's yaw) changes neither a ray's slope dz / |d_xy| nor its azimuth
    relative to the camera heading, so both are per-camera constants used to bound which image
    columns (by azimuth) and rows (by slope) can possibly see a given box.
    """

    dirs: np.ndarray  # (W, H, 3) unit rays, column-major
    column_azimuth_low: np.ndarray  # (W,) azimuth range of each column's rays [rad]
    column_azimuth_high: np.ndarray
    row_slope_low: np.ndarray  # (H,) slope range of each row's rays over all columns
    row_slope_high: np.ndarray

    @classmethod
    def from_rays(cls, rays_hw: np.ndarray, dtype=np.float32) -> RayBundle:
        rays = np.ascontiguousarray(np.swapaxes(rays_hw, 0, 1)).astype(dtype)  # (W, H, 3)
        horizontal = np.hypot(rays[..., 0], rays[..., 1]).astype(np.float64)
        azimuths = np.arctan2(rays[..., 1], rays[..., 0]).astype(np.float64)
        vertical = horizontal < 1e-6  # straight up/down: any azimuth
        slopes = rays[..., 2] / np.maximum(horizontal, 1e-12)
        margin = 1e-4
        return cls(
            dirs=rays,
            column_azimuth_low=np.where(vertical.any(axis=1), -np.pi, azimuths.min(axis=1) - margin),
            column_azimuth_high=np.where(vertical.any(axis=1), np.pi, azimuths.max(axis=1) + margin),
            row_slope_low=slopes.min(axis=0) - margin,
            row_slope_high=slopes.max(axis=0) + margin,
        )


def _first_last(mask: np.ndarray) -> tuple[int, int] | None:
    hits = np.flatnonzero(mask)
    return (int(hits[0]), int(hits[-1]) + 1) if len(hits) else None


def cast_boxes_windowed(
    origin: np.ndarray, dirs: np.ndarray, bundle: RayBundle, boxes: BoxArrays, yaw: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Same result as :func:`cast_boxes`, much faster: a z-buffer over boxes where each box is only
    slab-tested against the image rectangle that can see it, the columns whose azimuths reach its
    corners and the rows whose slopes pass between its base and top somewhere between its nearest
    and farthest horizontal distance. The cost scales with the boxes' on-screen area.

    ``dirs``: (W, H, 3) world rays (``bundle.dirs`` rotated by ``yaw``). Returns (t, box_index,
    face_axis), each (W, H).
    """
    from .geometry import points_to_rect_distance, rect_corners

    width, height = dirs.shape[:2]
    best_t = np.full((width, height), np.inf, dtype=dirs.dtype)
    best_index = np.full((width, height), -1, dtype=np.int64)
    best_axis = np.zeros((width, height), dtype=np.int8)
    if len(boxes) == 0:
        return best_t, best_index, best_axis
    box_low, box_high = box_azimuth_intervals(boxes, origin, yaw)
    corners = rect_corners(boxes.centers, boxes.halves, boxes.yaws)
    far = np.linalg.norm(corners - origin[:2], axis=2).max(axis=1)
    cos_all, sin_all = np.cos(boxes.yaws), np.sin(boxes.yaws)
    for i in range(len(boxes)):
        if box_low[i] <= box_high[i]:
            columns = (bundle.column_azimuth_high >= box_low[i]) & (bundle.column_azimuth_low <= box_high[i])
        else:  # interval through the back: [box_low, pi] U [-pi, box_high]
            columns = (bundle.column_azimuth_high >= box_low[i]) | (bundle.column_azimuth_low <= box_high[i])
        col_range = _first_last(columns)
        if col_range is None:
            continue
        # A ray of slope s is at height h + s * r after r metres horizontally; it can meet the box
        # only for r in [near, far], so s must lie between these bounds.
        near = max(
            float(
                points_to_rect_distance(origin[None, :2], boxes.centers[i], boxes.halves[i], boxes.yaws[i])[0]
            ),
            1e-6,
        )
        base_z, top_z = float(boxes.bases[i] - origin[2]), float(boxes.tops[i] - origin[2])
        slope_low = base_z / near if base_z <= 0 else base_z / far[i]
        slope_high = top_z / near if top_z >= 0 else top_z / far[i]
        row_range = _first_last((bundle.row_slope_high >= slope_low) & (bundle.row_slope_low <= slope_high))
        if row_range is None:
            continue
        window = (slice(*col_range), slice(*row_range))
        d = dirs[window]
        # Python floats are "weak" scalars in numpy 2: the arrays keep the rays' dtype.
        cos, sin = float(cos_all[i]), float(sin_all[i])
        rel_x, rel_y = float(origin[0] - boxes.centers[i, 0]), float(origin[1] - boxes.centers[i, 1])
        origin_x, origin_y = cos * rel_x + sin * rel_y, -sin * rel_x + cos * rel_y
        half_x, half_y = float(boxes.halves[i, 0]), float(boxes.halves[i, 1])
        inv_x = _safe_inverse(cos * d[..., 0] + sin * d[..., 1])
        inv_y = _safe_inverse(-sin * d[..., 0] + cos * d[..., 1])
        inv_z = _safe_inverse(d[..., 2])
        ax, bx = (-half_x - origin_x) * inv_x, (half_x - origin_x) * inv_x
        ay, by = (-half_y - origin_y) * inv_y, (half_y - origin_y) * inv_y
        az, bz = base_z * inv_z, top_z * inv_z
        near_x, near_y, near_z = np.minimum(ax, bx), np.minimum(ay, by), np.minimum(az, bz)
        entry = np.maximum(np.maximum(near_x, near_y), near_z)
        exit_ = np.minimum(np.minimum(np.maximum(ax, bx), np.maximum(ay, by)), np.maximum(az, bz))
        current = best_t[window]
        closer = (entry <= exit_) & (entry > _EPS) & (entry < current)
        if not closer.any():
            continue
        hit = entry[closer]
        current[closer] = hit
        best_index[window][closer] = i
        best_axis[window][closer] = np.where(near_x[closer] >= hit, 0, np.where(near_y[closer] >= hit, 1, 2))
    return best_t, best_index, best_axis


def _hash01(ix: np.ndarray, iy: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer lattice cell (a 32-bit mix)."""
    mask = np.int64(0xFFFFFFFF)
    h = (
        ix.astype(np.int64) * 374761393
        + iy.astype(np.int64) * 668265263
        + (np.asarray(seed, np.int64) & 0x7FFFFFFF) * 2246822519
    ) & mask
    h = ((h ^ (h >> 13)) * 1274126177) & mask
    h = h ^ (h >> 16)
    return h.astype(np.float64) / 4294967296.0


def _value_noise(u: np.ndarray, v: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Smooth noise in [0, 1]: bilinear interpolation of lattice hashes with smoothstep weights."""
    iu, iv = np.floor(u), np.floor(v)
    fu, fv = u - iu, v - iv
    fu, fv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)
    c00, c10 = _hash01(iu, iv, seed), _hash01(iu + 1, iv, seed)
    c01, c11 = _hash01(iu, iv + 1, seed), _hash01(iu + 1, iv + 1, seed)
    return (c00 * (1 - fu) + c10 * fu) * (1 - fv) + (c01 * (1 - fu) + c11 * fu) * fv


def pattern_darkening(
    pattern: int, u: np.ndarray, v: np.ndarray, scale: np.ndarray, seed: np.ndarray
) -> np.ndarray:
    """How dark (0..1) texture ``pattern`` is at surface coordinates (u, v) [m]; the caller
    multiplies colour by ``1 - contrast * darkening``. ``scale`` is the pattern period [m]."""
    su, sv = u / scale, v / scale
    if pattern == PATTERN_PLAIN:
        return np.zeros_like(u)
    if pattern == PATTERN_STRIPES:
        return (np.mod(su, 1.0) < 0.5).astype(np.float64)
    if pattern == PATTERN_BANDS:
        return (np.mod(sv, 1.0) < 0.5).astype(np.float64)
    if pattern == PATTERN_CHECKER:
        return (np.mod(np.floor(su) + np.floor(sv), 2) == 1).astype(np.float64)
    if pattern == PATTERN_NOISE:
        return 0.65 * _value_noise(su, sv, seed) + 0.35 * _value_noise(4 * su, 4 * sv, seed + 1)
    if pattern == PATTERN_DOTS:
        du, dv = np.mod(su, 1.0) - 0.5, np.mod(sv, 1.0) - 0.5
        return (du * du + dv * dv < 0.3**2).astype(np.float64)
    if pattern == PATTERN_DIAGONAL:
        return (np.mod(su + sv, 1.0) < 0.5).astype(np.float64)
    if pattern == PATTERN_TILES:
        grout = (np.mod(su, 1.0) < 0.05) | (np.mod(sv, 1.0) < 0.05)
        return np.where(grout, 1.0, 0.3 * _hash01(np.floor(su), np.floor(sv), seed))
    raise ValueError(f"unknown texture pattern {pattern}")


def _textured(patterns, u, v, scales, contrasts, seeds) -> np.ndarray:
    """Per-pixel multiplier 1 - contrast * darkening for pixels with (possibly different) patterns."""
    out = np.ones(len(u))
    for pattern in np.unique(patterns):
        sel = patterns == pattern
        out[sel] = 1.0 - contrasts[sel] * pattern_darkening(
            int(pattern), u[sel], v[sel], scales[sel], seeds[sel]
        )
    return out


class Renderer:
    """Renders a camera of a fixed image size; ray directions are computed once.

    ``dtype`` float32 halves the memory traffic of the (boxes x pixels) slab test; hit points are
    then good to about 1e-6 relative, far below a pixel's footprint.
    """

    def __init__(self, camera: CameraModel, height: int = 64, width: int = 85, dtype=np.float32) -> None:
        self.camera = camera
        self.height, self.width = int(height), int(width)
        self.dtype = dtype
        self.rays = RayBundle.from_rays(camera.ray_directions(self.height, self.width), dtype)
        self.robot_rays_by_column = self.rays.dirs
        self.looks_down = self.robot_rays_by_column.reshape(-1, 3)[:, 2] < -1e-12
        self._plane_cache: dict[float | None, np.ndarray] = {}

    def world_rays(self, pose) -> tuple[np.ndarray, np.ndarray]:
        """Optical centre (3,) and unit world-frame ray directions (H, W, 3) for a robot pose."""
        origin, yaw = camera_pose(self.camera, pose)
        return origin, np.swapaxes(rotate_rays_to_world(self.robot_rays_by_column, yaw), 0, 1)

    def render(
        self, world: World, pose, *, noise_std: float = 0.0, rng: np.random.Generator | None = None
    ) -> Frame:
        """Render ``world`` from a robot at ``pose`` (x, y, yaw). ``noise_std`` > 0 adds Gaussian
        pixel noise (in 0..255 units) drawn from ``rng`` to the RGB only."""
        origin, yaw = camera_pose(self.camera, pose)
        dirs = rotate_rays_to_world(self.robot_rays_by_column, yaw)
        boxes = world.arrays
        t_box, box_index, face_axis = cast_boxes_windowed(origin, dirs, self.rays, boxes, yaw)
        # Everything below works on the column-major ray list; images are transposed at the end.
        dirs = dirs.reshape(-1, 3)
        t_box, box_index, face_axis = t_box.reshape(-1), box_index.reshape(-1), face_axis.reshape(-1)
        # Rotation about z keeps each ray's z component, so floor/ceiling ranges are per-camera constants.
        t_plane = self._plane_ranges(world.ceiling_height)
        is_box = t_box < t_plane
        is_floor = ~is_box & self.looks_down
        t_hit = np.where(is_box, t_box, t_plane)

        object_id = np.full(len(dirs), SKY_ID, dtype=np.int32)
        object_id[is_floor] = FLOOR_ID
        box_rays = np.flatnonzero(is_box)
        box_index = box_index[box_rays]
        object_id[box_rays] = boxes.ids[box_index]

        rgb = self._shade(
            world, origin, dirs, t_hit, box_rays, np.flatnonzero(is_floor), box_index, face_axis[box_rays]
        )
        if noise_std > 0:
            rng = rng if rng is not None else np.random.default_rng(0)
            rgb = rgb + rng.normal(0.0, noise_std / 255.0, rgb.shape).astype(np.float32)

        def image(values: np.ndarray) -> np.ndarray:  # column-major ray list -> (H, W, ...) image
            return np.ascontiguousarray(
                np.swapaxes(values.reshape(self.width, self.height, *values.shape[1:]), 0, 1)
            )

        return Frame(
            rgb=image((np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)),
            traversable=image(is_floor),
            depth=image(t_hit.astype(np.float32)),
            object_id=image(object_id),
        )

    def _plane_ranges(self, ceiling_height: float | None) -> np.ndarray:
        """Range (P,) along each ray to the floor (rays looking down) or to the ceiling (rays looking
        up; ``inf`` without a ceiling), cached per ceiling height."""
        if ceiling_height not in self._plane_cache:
            dz = self.robot_rays_by_column.reshape(-1, 3)[:, 2].astype(np.float64)
            height = self.camera.height_m
            t = np.full(len(dz), np.inf)
            t[self.looks_down] = -height / dz[self.looks_down]
            if ceiling_height is not None:
                up = dz > 1e-12
                t[up] = (ceiling_height - height) / dz[up]
            self._plane_cache[ceiling_height] = t
        return self._plane_cache[ceiling_height]

    def _shade(self, world, origin, dirs, t_hit, box_rays, floor_rays, box_index, face_axis) -> np.ndarray:
        light = world.lighting
        light_dir = np.asarray(light.direction, dtype=np.float64)
        light_dir = light_dir / np.linalg.norm(light_dir)
        rgb = np.empty((len(dirs), 3), dtype=np.float32)
        rgb[:] = world.sky_color

        def falloff(rays: np.ndarray) -> np.ndarray:
            return 1.0 / (1.0 + (t_hit[rays] / light.falloff_m) ** 2)

        # Floor: (u, v) = world (x, y); normal +z.
        floor = world.floor
        floor_xy = origin[:2] + dirs[floor_rays, :2] * t_hit[floor_rays, None]
        n = len(floor_rays)
        tex = 1.0 - floor.contrast * pattern_darkening(
            floor.pattern, floor_xy[:, 0], floor_xy[:, 1], np.full(n, floor.scale), np.full(n, floor.seed)
        )
        lit = light.ambient + light.diffuse * max(light_dir[2], 0.0)
        rgb[floor_rays] = np.asarray(floor.color) * (tex * lit * falloff(floor_rays))[:, None]

        # Ceiling: lit by the ambient term only (the light is above it), darker with distance.
        is_ceiling = np.isfinite(t_hit) & (dirs[:, 2] > 0)
        is_ceiling[box_rays] = False
        ceiling_rays = np.flatnonzero(is_ceiling)
        rgb[ceiling_rays] = (
            np.asarray(world.ceiling_color)
            * ((light.ambient + 0.25 * light.diffuse) * falloff(ceiling_rays))[:, None]
        )

        # Boxes: texture coordinates on the entered face, Lambert shading with its world normal.
        if len(box_rays):
            boxes = world.arrays
            points = origin + dirs[box_rays] * t_hit[box_rays, None]
            cos, sin = np.cos(boxes.yaws)[box_index], np.sin(boxes.yaws)[box_index]
            rel = points[:, :2] - boxes.centers[box_index]
            local_x = cos * rel[:, 0] + sin * rel[:, 1]
            local_y = -sin * rel[:, 0] + cos * rel[:, 1]
            height = points[:, 2]
            u = np.where(face_axis == 0, local_y, local_x)
            v = np.where(face_axis == 2, local_y, height)
            tex = _textured(
                boxes.patterns[box_index],
                u,
                v,
                boxes.scales[box_index],
                boxes.contrasts[box_index],
                boxes.seeds[box_index],
            )
            normal_local_x = np.where(face_axis == 0, np.sign(local_x), 0.0)
            normal_local_y = np.where(face_axis == 1, np.sign(local_y), 0.0)
            normal_z = np.where(face_axis == 2, np.sign(height - boxes.bases[box_index] - 1e-9), 0.0)
            cos_light = (
                (cos * normal_local_x - sin * normal_local_y) * light_dir[0]
                + (sin * normal_local_x + cos * normal_local_y) * light_dir[1]
                + normal_z * light_dir[2]
            )
            lit = light.ambient + light.diffuse * np.maximum(cos_light, 0.0)
            colors = boxes.colors[box_index]
            if world.wall_trim_height > 0:  # a darker skirting board along the foot of walls
                trim = (
                    (boxes.kinds[box_index] == KIND_WALL)
                    & (face_axis < 2)
                    & (height < world.wall_trim_height)
                )
                colors = np.where(trim[:, None], np.asarray(world.wall_trim_color), colors)
            rgb[box_rays] = colors * (tex * lit * falloff(box_rays))[:, None]
        return rgb


_RENDERERS: dict[tuple, Renderer] = {}


def render_frame(
    world: World, camera: CameraModel | str, pose, height: int = 64, width: int = 85, **kwargs
) -> Frame:
    """Render one frame; ``camera`` is a :class:`CameraModel` or a robot name. Renderers (their
    precomputed rays) are cached per (camera, size)."""
    if isinstance(camera, str):
        camera = get_robot(camera).camera
    key = (camera, int(height), int(width))
    if key not in _RENDERERS:
        _RENDERERS[key] = Renderer(camera, height, width)
    return _RENDERERS[key].render(world, pose, **kwargs)
