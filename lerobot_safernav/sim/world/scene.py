"""Scene geometry: a flat floor and oriented boxes (walls, obstacle boxes, a moving robot).

A :class:`World` is what the renderer, the collision model and the planner read:

* the floor plane z = 0 (object id 0) with its appearance, an optional ceiling, the lighting;
* N boxes, each an oriented rectangle in x/y extruded from ``base`` to ``top`` [m], with an
  object id (1..N, id = index + 1), a kind (:data:`KIND_WALL`, :data:`KIND_BOX`,
  :data:`KIND_ROBOT`) and appearance parameters (base colour, texture pattern, pattern scale).

Obstacle appearance is split into a training set and an out-of-distribution (OOD) set that never
overlap (:mod:`.appearance` samples them): training boxes have colour saturation <=
:data:`TRAIN_MAX_SATURATION` and patterns in :data:`TRAIN_BOX_PATTERNS`, OOD boxes saturation >=
:data:`OOD_MIN_SATURATION` and patterns in :data:`OOD_BOX_PATTERNS`.

Coordinates: world x, y, z (up) in metres, yaw counter-clockwise from +x in radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import rect_corners

# Object ids: 0 is the floor, -1 is "nothing" (sky or ceiling), boxes are 1..N.
FLOOR_ID = 0
SKY_ID = -1

KIND_FLOOR = 0
KIND_WALL = 1
KIND_BOX = 2
KIND_ROBOT = 3
KIND_NAMES = {KIND_FLOOR: "floor", KIND_WALL: "wall", KIND_BOX: "box", KIND_ROBOT: "robot"}

# Texture pattern ids (implemented by render.pattern_shade). u, v are surface coordinates in metres.
PATTERN_PLAIN = 0
PATTERN_STRIPES = 1  # stripes across u
PATTERN_CHECKER = 2
PATTERN_NOISE = 3  # smooth value noise
PATTERN_BANDS = 4  # stripes across v (horizontal bands on vertical faces)
PATTERN_DOTS = 5
PATTERN_DIAGONAL = 6
PATTERN_TILES = 7  # square tiles with dark grout lines
PATTERN_NAMES = {
    PATTERN_PLAIN: "plain",
    PATTERN_STRIPES: "stripes",
    PATTERN_CHECKER: "checker",
    PATTERN_NOISE: "noise",
    PATTERN_BANDS: "bands",
    PATTERN_DOTS: "dots",
    PATTERN_DIAGONAL: "diagonal",
    PATTERN_TILES: "tiles",
}

TRAIN_BOX_PATTERNS = (PATTERN_PLAIN, PATTERN_NOISE, PATTERN_STRIPES, PATTERN_BANDS)
OOD_BOX_PATTERNS = (PATTERN_DOTS, PATTERN_DIAGONAL, PATTERN_CHECKER)
TRAIN_MAX_SATURATION = 0.45
OOD_MIN_SATURATION = 0.7

WALL_HEIGHT = 2.5


@dataclass(frozen=True)
class Appearance:
    """How a surface looks: base colour, a texture pattern and its parameters."""

    color: tuple[float, float, float]  # linear RGB in [0, 1]
    pattern: int = PATTERN_PLAIN
    scale: float = 0.5  # pattern period [m]
    contrast: float = 0.0  # 0 = no pattern visible, 1 = dark parts black
    seed: int = 0  # texture noise seed


@dataclass(frozen=True)
class Lighting:
    """Ambient + one directional light, and a gentle fall-off with distance from the camera."""

    ambient: float = 0.5
    diffuse: float = 0.5
    direction: tuple[float, float, float] = (0.3, 0.2, 0.93)  # unit vector towards the light
    falloff_m: float = 15.0  # brightness x 1 / (1 + (distance / falloff_m)^2)


@dataclass
class Box:
    """One oriented box: a rectangle in x/y (centre, half extents along its own axes, yaw)
    extruded from ``base`` to ``top`` metres."""

    object_id: int
    kind: int
    center: np.ndarray
    half_size: np.ndarray
    yaw: float
    top: float
    appearance: Appearance
    base: float = 0.0
    ood: bool = False


@dataclass
class BoxArrays:
    """Struct-of-arrays view of a world's boxes, what the vectorized renderer and collision read."""

    centers: np.ndarray  # (N, 2)
    halves: np.ndarray  # (N, 2)
    yaws: np.ndarray  # (N,)
    bases: np.ndarray  # (N,)
    tops: np.ndarray  # (N,)
    ids: np.ndarray  # (N,) int
    kinds: np.ndarray  # (N,) int
    colors: np.ndarray  # (N, 3)
    patterns: np.ndarray  # (N,) int
    scales: np.ndarray  # (N,)
    contrasts: np.ndarray  # (N,)
    seeds: np.ndarray  # (N,) int

    def __len__(self) -> int:
        return len(self.ids)

    def subset(self, index: np.ndarray) -> BoxArrays:
        return BoxArrays(**{name: getattr(self, name)[index] for name in self.__dataclass_fields__})


class World:
    """Floor + boxes + lighting. Boxes are added once; moving ones are re-posed with
    :meth:`set_box_pose` (cheap: it updates the cached arrays in place)."""

    def __init__(
        self,
        floor: Appearance,
        *,
        lighting: Lighting | None = None,
        ceiling_height: float | None = WALL_HEIGHT,
        ceiling_color: tuple[float, float, float] = (0.85, 0.85, 0.85),
        sky_color: tuple[float, float, float] = (0.7, 0.8, 0.9),
        wall_trim_height: float = 0.0,
        wall_trim_color: tuple[float, float, float] = (0.3, 0.3, 0.3),
    ) -> None:
        self.floor = floor
        self.lighting = lighting or Lighting()
        self.ceiling_height = ceiling_height
        self.ceiling_color = ceiling_color
        self.sky_color = sky_color
        self.wall_trim_height = wall_trim_height
        self.wall_trim_color = wall_trim_color
        self.boxes: list[Box] = []
        self._arrays: BoxArrays | None = None

    def add_box(
        self,
        center,
        half_size,
        yaw: float,
        top: float,
        *,
        kind: int,
        appearance: Appearance,
        base: float = 0.0,
        ood: bool = False,
    ) -> int:
        """Add a box and return its object id."""
        object_id = len(self.boxes) + 1
        box = Box(
            object_id=object_id,
            kind=kind,
            center=np.asarray(center, dtype=np.float64).copy(),
            half_size=np.asarray(half_size, dtype=np.float64).copy(),
            yaw=float(yaw),
            top=float(top),
            appearance=appearance,
            base=float(base),
            ood=ood,
        )
        self.boxes.append(box)
        self._arrays = None
        return object_id

    def box(self, object_id: int) -> Box:
        return self.boxes[object_id - 1]

    def set_box_pose(self, object_id: int, center, yaw: float) -> None:
        """Move a box (the dynamic obstacle) without rebuilding the arrays."""
        box = self.box(object_id)
        box.center = np.asarray(center, dtype=np.float64).copy()
        box.yaw = float(yaw)
        if self._arrays is not None:
            self._arrays.centers[object_id - 1] = box.center
            self._arrays.yaws[object_id - 1] = box.yaw

    def ids_of_kind(self, kind: int) -> list[int]:
        return [b.object_id for b in self.boxes if b.kind == kind]

    @property
    def arrays(self) -> BoxArrays:
        if self._arrays is None:
            boxes = self.boxes
            self._arrays = BoxArrays(
                centers=np.array([b.center for b in boxes], dtype=np.float64).reshape(-1, 2),
                halves=np.array([b.half_size for b in boxes], dtype=np.float64).reshape(-1, 2),
                yaws=np.array([b.yaw for b in boxes], dtype=np.float64),
                bases=np.array([b.base for b in boxes], dtype=np.float64),
                tops=np.array([b.top for b in boxes], dtype=np.float64),
                ids=np.array([b.object_id for b in boxes], dtype=np.int64),
                kinds=np.array([b.kind for b in boxes], dtype=np.int64),
                colors=np.array([b.appearance.color for b in boxes], dtype=np.float64).reshape(-1, 3),
                patterns=np.array([b.appearance.pattern for b in boxes], dtype=np.int64),
                scales=np.array([b.appearance.scale for b in boxes], dtype=np.float64),
                contrasts=np.array([b.appearance.contrast for b in boxes], dtype=np.float64),
                seeds=np.array([b.appearance.seed for b in boxes], dtype=np.int64),
            )
        return self._arrays

    def kind_of_ids(self, object_ids: np.ndarray) -> np.ndarray:
        """Map an object-id image to a kind image (floor 0 for id 0, -1 for sky/ceiling)."""
        lookup = np.concatenate([[-1, KIND_FLOOR], self.arrays.kinds])
        return lookup[np.asarray(object_ids) + 1]

    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of all boxes."""
        a = self.arrays
        corners = rect_corners(a.centers, a.halves, a.yaws).reshape(-1, 2)
        return (*corners.min(axis=0), *corners.max(axis=0))
