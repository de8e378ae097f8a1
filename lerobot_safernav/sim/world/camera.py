"""Camera models and the three robots of the paper.

A :class:`CameraModel` turns pixel indices into unit ray directions in the robot frame
(x forward, y left, z up, origin on the floor below the robot centre) and back. Two projections:

* ``"pinhole"``: u = f * tan(angle) with f = (W / 2) / tan(hfov / 2);
* ``"fisheye"``: equidistant, r = f * theta with f = (W / 2) / (hfov / 2), theta the angle from the
  optical axis (the model of wide-angle lenses such as LoCoBot's 170 degree fisheye). Corner pixels
  of a 4:3 image then look more than 90 degrees off-axis, as a real image circle's edge does.

Pixels are square and the principal point is the image centre, so the vertical field of view
follows from the horizontal one and the aspect ratio; pixel (row i, column j) looks through its
centre (j + 0.5, i + 0.5). ``pitch_deg`` > 0 tilts the camera down.

:data:`ROBOTS` holds the paper's appendix table: camera field of view, camera height, the camera's
x-offset from the robot's geometric centre, and the footprint (length x width) and height.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from lerobot_safernav.robots import ROBOT_PRESETS, RobotPreset


@dataclass(frozen=True)
class CameraModel:
    """A forward-looking camera mounted on a robot."""

    hfov_deg: float
    projection: str = "pinhole"  # "pinhole" or "fisheye" (equidistant)
    height_m: float = 0.25  # optical centre above the floor
    x_offset_m: float = 0.0  # forward offset from the robot's geometric centre (negative = behind)
    pitch_deg: float = 0.0  # positive = tilted down

    def __post_init__(self) -> None:
        if self.projection not in ("pinhole", "fisheye"):
            raise ValueError(f"projection must be 'pinhole' or 'fisheye', got {self.projection!r}")
        if self.projection == "pinhole" and not 0 < self.hfov_deg < 180:
            raise ValueError(f"a pinhole camera needs 0 < hfov < 180 degrees, got {self.hfov_deg}")

    def focal_px(self, width: int) -> float:
        """Focal length in pixels for an image ``width`` pixels wide."""
        half_fov = np.radians(self.hfov_deg) / 2
        if self.projection == "pinhole":
            return (width / 2) / np.tan(half_fov)
        return (width / 2) / half_fov

    def _pitch_axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Optical axis, image-right and image-down unit vectors in the robot frame."""
        pitch = np.radians(self.pitch_deg)
        forward = np.array([np.cos(pitch), 0.0, -np.sin(pitch)])
        right = np.array([0.0, -1.0, 0.0])
        down = np.array([-np.sin(pitch), 0.0, -np.cos(pitch)])
        return forward, right, down

    def ray_directions(self, height: int, width: int) -> np.ndarray:
        """Unit ray directions (H, W, 3) in the robot frame, one through each pixel centre."""
        return _ray_directions(self, int(height), int(width)).copy()

    def off_axis_cosines(self, height: int, width: int) -> np.ndarray:
        """cos(angle between each pixel's ray and the optical axis), (H, W): multiply a ray-range
        depth image by it to get the optical-axis (z-buffer) depth."""
        forward, _, _ = self._pitch_axes()
        return _ray_directions(self, int(height), int(width)) @ forward

    def project(self, points: np.ndarray, height: int, width: int) -> np.ndarray:
        """Pixel coordinates (..., 2) as (column, row), continuous, of points (..., 3) given in the
        robot frame (x forward, y left, z up from the floor). Pixel (i, j) spans [j, j+1) x [i, i+1)."""
        points = np.asarray(points, dtype=np.float64)
        rel = points - np.array([self.x_offset_m, 0.0, self.height_m])
        forward, right, down = self._pitch_axes()
        zc, xc, yc = rel @ forward, rel @ right, rel @ down
        f = self.focal_px(width)
        if self.projection == "pinhole":
            u, v = f * xc / zc, f * yc / zc
        else:
            theta = np.arctan2(np.hypot(xc, yc), zc)
            phi = np.arctan2(yc, xc)
            u, v = f * theta * np.cos(phi), f * theta * np.sin(phi)
        return np.stack([u + width / 2, v + height / 2], axis=-1)


@lru_cache(maxsize=32)
def _ray_directions(camera: CameraModel, height: int, width: int) -> np.ndarray:
    f = camera.focal_px(width)
    x_img = (np.arange(width) + 0.5 - width / 2) / f  # right, in focal units
    y_img = (np.arange(height) + 0.5 - height / 2) / f  # down
    xx, yy = np.meshgrid(x_img, y_img)
    if camera.projection == "pinhole":
        along, right, down = np.ones_like(xx), xx, yy
    else:
        theta = np.hypot(xx, yy)  # equidistant: radius in focal units is the off-axis angle
        scale = np.where(theta > 1e-12, np.sin(theta) / np.maximum(theta, 1e-12), 1.0)
        along, right, down = np.cos(theta), xx * scale, yy * scale
    forward_axis, right_axis, down_axis = camera._pitch_axes()
    dirs = along[..., None] * forward_axis + right[..., None] * right_axis + down[..., None] * down_axis
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    dirs.setflags(write=False)
    return dirs


@dataclass(frozen=True)
class RobotSpec:
    """A robot platform: its camera, rectangular footprint and motion limits."""

    name: str
    camera: CameraModel
    length_m: float  # footprint along x (forward)
    width_m: float  # footprint along y
    height_m: float
    max_linear_speed: float = 0.2  # m/s, the paper's common limit for all robots
    max_angular_speed: float = 0.8  # rad/s
    published_resolution: tuple[int, int] = (320, 240)  # (W, H) of the real camera topic

    @property
    def half_size(self) -> np.ndarray:
        """Footprint half extents (along x, along y)."""
        return np.array([self.length_m / 2, self.width_m / 2])

    @property
    def half_diagonal(self) -> float:
        return float(np.hypot(self.length_m, self.width_m) / 2)


def robot_spec(preset: RobotPreset) -> RobotSpec:
    """The simulated robot of a :class:`~lerobot_safernav.robots.RobotPreset` (the paper's table)."""
    length, width, height = preset.size_m
    camera = CameraModel(
        hfov_deg=preset.hfov_deg,
        projection=preset.projection,
        height_m=preset.camera_height_m,
        x_offset_m=preset.camera_x_offset_m,
    )
    return RobotSpec(
        preset.name,
        camera,
        length_m=length,
        width_m=width,
        height_m=height,
        max_linear_speed=preset.max_v,
        max_angular_speed=preset.max_w,
        published_resolution=preset.published_resolution,
    )


ROBOTS: dict[str, RobotSpec] = {name: robot_spec(preset) for name, preset in ROBOT_PRESETS.items()}


def get_robot(robot: str | RobotSpec) -> RobotSpec:
    """A :class:`RobotSpec` by name (``robomaster``, ``turtlebot4``, ``locobot``) or as given."""
    if isinstance(robot, RobotSpec):
        return robot
    try:
        return ROBOTS[robot.lower()]
    except KeyError:
        raise ValueError(f"unknown robot {robot!r}; expected one of {sorted(ROBOTS)}") from None
