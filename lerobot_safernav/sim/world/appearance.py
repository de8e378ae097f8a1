"""Appearance sampling: randomized floor, walls, lighting and obstacle looks per layout.

Training boxes get muted colours and plain/noise/stripe/band textures, OOD boxes (the test layouts'
default, as the paper's test-time plastic boxes are unseen objects) saturated colours and
dot/diagonal/checker textures; the two sets never overlap (see :mod:`.scene`).
"""

from __future__ import annotations

import colorsys

import numpy as np

from .scene import (
    OOD_BOX_PATTERNS,
    OOD_MIN_SATURATION,
    PATTERN_BANDS,
    PATTERN_CHECKER,
    PATTERN_NOISE,
    PATTERN_PLAIN,
    PATTERN_STRIPES,
    PATTERN_TILES,
    TRAIN_BOX_PATTERNS,
    TRAIN_MAX_SATURATION,
    WALL_HEIGHT,
    Appearance,
    Lighting,
    World,
)


def hsv_color(h: float, s: float, v: float) -> tuple[float, float, float]:
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h % 1.0, s, v))


def saturation_of(color) -> float:
    """HSV saturation of an RGB colour (what separates training from OOD box colours)."""
    return colorsys.rgb_to_hsv(*color)[1]


def random_seed(rng: np.random.Generator) -> int:
    return int(rng.integers(0, 2**31 - 1))


def sample_box_appearance(rng: np.random.Generator, ood: bool) -> Appearance:
    """Obstacle box appearance from the training set (muted colours, plain/noise/stripe/band
    textures) or the disjoint OOD set (saturated colours, dot/diagonal/checker textures)."""
    if ood:
        color = hsv_color(rng.uniform(0, 1), rng.uniform(OOD_MIN_SATURATION, 1.0), rng.uniform(0.55, 0.95))
        pattern = int(rng.choice(OOD_BOX_PATTERNS))
    else:
        color = hsv_color(rng.uniform(0, 1), rng.uniform(0.0, TRAIN_MAX_SATURATION), rng.uniform(0.3, 0.9))
        pattern = int(rng.choice(TRAIN_BOX_PATTERNS))
    return Appearance(
        color, pattern, scale=rng.uniform(0.08, 0.25), contrast=rng.uniform(0.15, 0.45), seed=random_seed(rng)
    )


def sample_world(rng: np.random.Generator) -> World:
    """An empty world with randomized floor, ceiling, wall trim and lighting (per episode)."""
    floor_pattern = int(
        rng.choice([PATTERN_PLAIN, PATTERN_CHECKER, PATTERN_NOISE, PATTERN_TILES, PATTERN_STRIPES])
    )
    floor = Appearance(
        hsv_color(rng.uniform(0, 1), rng.uniform(0.0, 0.45), rng.uniform(0.3, 0.75)),
        floor_pattern,
        scale=rng.uniform(0.3, 1.0),
        contrast=rng.uniform(0.1, 0.35),
        seed=random_seed(rng),
    )
    azimuth, elevation = rng.uniform(0, 2 * np.pi), rng.uniform(np.radians(30), np.radians(75))
    lighting = Lighting(
        ambient=rng.uniform(0.35, 0.6),
        diffuse=rng.uniform(0.3, 0.6),
        direction=(
            float(np.cos(elevation) * np.cos(azimuth)),
            float(np.cos(elevation) * np.sin(azimuth)),
            float(np.sin(elevation)),
        ),
        falloff_m=rng.uniform(10.0, 25.0),
    )
    ceiling_value = rng.uniform(0.6, 0.95)
    return World(
        floor,
        lighting=lighting,
        ceiling_height=WALL_HEIGHT,
        ceiling_color=hsv_color(rng.uniform(0, 1), rng.uniform(0, 0.15), ceiling_value),
        wall_trim_height=float(rng.choice([0.0, rng.uniform(0.06, 0.15)])),
        wall_trim_color=hsv_color(rng.uniform(0, 1), rng.uniform(0, 0.4), rng.uniform(0.1, 0.45)),
    )


def sample_wall_appearance(rng: np.random.Generator) -> Appearance:
    pattern = int(rng.choice([PATTERN_PLAIN, PATTERN_NOISE, PATTERN_BANDS, PATTERN_STRIPES]))
    return Appearance(
        hsv_color(rng.uniform(0, 1), rng.uniform(0.0, 0.3), rng.uniform(0.55, 0.95)),
        pattern,
        scale=rng.uniform(0.3, 1.5),
        contrast=rng.uniform(0.04, 0.2),
        seed=random_seed(rng),
    )


def robot_obstacle_appearance(rng: np.random.Generator) -> Appearance:
    """A grey robot body with dark bands: unlike any training box."""
    color = hsv_color(rng.uniform(0, 1), rng.uniform(0, 0.2), rng.uniform(0.35, 0.5))
    return Appearance(color, PATTERN_BANDS, scale=0.12, contrast=0.6, seed=random_seed(rng))
