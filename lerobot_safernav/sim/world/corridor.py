"""Corridor construction: walls along a route (mitred corners, end caps, openings), side
corridors, doorways, wall landmarks (doors, posters) and obstacle boxes along the route.

Boxes stand at random positions along the route (seeded ``numpy.random.Generator``) and always
leave a lateral gap of at least ``min_gap`` so a robot can pass.
"""

from __future__ import annotations

import numpy as np

from .appearance import hsv_color, random_seed, sample_box_appearance
from .geometry import point_at_arclength, polyline_arclengths
from .scene import (
    KIND_BOX,
    KIND_WALL,
    PATTERN_BANDS,
    PATTERN_NOISE,
    PATTERN_PLAIN,
    PATTERN_STRIPES,
    WALL_HEIGHT,
    Appearance,
    World,
)

WALL_THICKNESS = 0.1
END_MARGIN = 0.6  # corridor extends this far behind the start and beyond the goal
MIN_GAP = 0.75  # lateral free gap every box leaves: widest robot (0.341 m) + 2 x 0.2 m margin
MIN_BOX_SPACING = 1.0  # along-route spacing of box centres [m]
SLALOM_GAP = (
    0.65  # face-to-face distance [m] to weave between boxes on opposite sides (widest robot: 0.341 m)
)


def _segment_frames(line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (K-1, 2) and left normals (K-1, 2) of a polyline's segments."""
    direction = np.diff(line, axis=0)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return direction, np.stack([-direction[:, 1], direction[:, 0]], axis=1)


def _subtract_intervals(
    span: tuple[float, float], holes: list[tuple[float, float]]
) -> list[tuple[float, float]]:
    pieces = [span]
    for lo, hi in holes:
        pieces = [p for a, b in pieces for p in ((a, min(b, lo)), (max(a, hi), b)) if p[1] - p[0] > 1e-6]
    return pieces


def add_corridor_walls(
    world: World,
    route: np.ndarray,
    width: float,
    appearance: Appearance,
    *,
    openings: list[tuple[float, int, float]] = (),
    end_margin: float = END_MARGIN,
    thickness: float = WALL_THICKNESS,
    height: float = WALL_HEIGHT,
) -> list[int]:
    """Walls along both sides of a corridor of ``width`` around ``route`` (any turn angles, mitred
    corners), closed by end caps ``end_margin`` behind the start and beyond the goal.

    ``openings``: (route arc length of the opening centre, side (+1 left / -1 right), opening width);
    the wall on that side gets a gap there. Each wall box's inner face lies exactly on the corridor
    edge, so the free width is exactly ``width``. Returns the wall object ids.
    """
    route = np.asarray(route, dtype=np.float64)
    direction, normal = _segment_frames(route)
    line = route.copy()
    line[0] -= direction[0] * end_margin
    line[-1] += direction[-1] * end_margin
    arcs = polyline_arclengths(route)
    half = width / 2.0
    ids = []
    for side in (1.0, -1.0):
        # Mitred offset vertices of this side's corridor edge.
        offsets = [line[0] + side * half * normal[0]]
        for k in range(1, len(line) - 1):
            miter = normal[k - 1] + normal[k]
            miter /= np.linalg.norm(miter)
            offsets.append(line[k] + side * half / float(miter @ normal[k - 1]) * miter)
        offsets.append(line[-1] + side * half * normal[-1])
        for k in range(len(line) - 1):
            start_long = float((offsets[k] - line[k]) @ direction[k])
            end_long = float((offsets[k + 1] - line[k]) @ direction[k])

            def outer_at(corner: int, side: float = side) -> bool:
                turn = (
                    direction[corner - 1, 0] * direction[corner, 1]
                    - direction[corner - 1, 1] * direction[corner, 0]
                )
                return side * turn < 0

            # Extend by the thickness at corridor ends (to meet the end caps) and at outer corners
            # (to fill the corner square); inner corners meet exactly at the mitre point.
            ext_start = thickness if (k == 0 or outer_at(k)) else 0.0
            ext_end = thickness if (k == len(line) - 2 or outer_at(k + 1)) else 0.0
            # Opening positions in this segment's longitudinal coordinate (from line[k]).
            seg_origin_arc = arcs[k] - (end_margin if k == 0 else 0.0)
            holes = [
                (s - w / 2 - seg_origin_arc, s + w / 2 - seg_origin_arc)
                for s, open_side, w in openings
                if open_side == side and arcs[k] <= s <= arcs[k + 1]
            ]
            for lo, hi in _subtract_intervals((start_long - ext_start, end_long + ext_end), holes):
                mid = line[k] + direction[k] * (lo + hi) / 2 + side * normal[k] * (half + thickness / 2)
                ids.append(
                    world.add_box(
                        mid,
                        ((hi - lo) / 2, thickness / 2),
                        np.arctan2(direction[k, 1], direction[k, 0]),
                        height,
                        kind=KIND_WALL,
                        appearance=appearance,
                    )
                )
    for end_point, end_dir, _end_normal, sign in (
        (line[0], direction[0], normal[0], -1.0),
        (line[-1], direction[-1], normal[-1], 1.0),
    ):
        ids.append(
            world.add_box(
                end_point + sign * end_dir * thickness / 2,
                (thickness / 2, half + thickness),
                np.arctan2(end_dir[1], end_dir[0]),
                height,
                kind=KIND_WALL,
                appearance=appearance,
            )
        )
    return ids


def add_side_corridor(
    world: World,
    route: np.ndarray,
    main_width: float,
    arc: float,
    side: float,
    width: float,
    depth: float,
    appearance: Appearance,
    thickness: float = WALL_THICKNESS,
    height: float = WALL_HEIGHT,
) -> tuple[np.ndarray, np.ndarray]:
    """A dead-end side corridor of ``width`` x ``depth`` behind an opening made by
    :func:`add_corridor_walls` (same ``arc``/``side``/``width``). Returns the side corridor's axis
    origin on the main corridor's centreline and its unit direction (pointing into it)."""
    point, heading = point_at_arclength(route, arc)
    along = np.array([np.cos(heading), np.sin(heading)])
    into = side * np.array([-along[1], along[0]])
    half_main = main_width / 2
    yaw_into = float(np.arctan2(into[1], into[0]))
    for sign in (-1.0, 1.0):  # the two side walls, outside the opening
        center = (
            point + into * (half_main + (depth + thickness) / 2) + sign * along * (width / 2 + thickness / 2)
        )
        world.add_box(
            center,
            ((depth + thickness) / 2, thickness / 2),
            yaw_into,
            height,
            kind=KIND_WALL,
            appearance=appearance,
        )
    center = point + into * (half_main + depth + thickness / 2)
    world.add_box(
        center,
        (thickness / 2, width / 2 + thickness),
        yaw_into,
        height,
        kind=KIND_WALL,
        appearance=appearance,
    )
    return point, into


def add_wall_landmarks(
    world: World,
    rng: np.random.Generator,
    route: np.ndarray,
    width: float,
    *,
    spacing: float = 2.5,
    corner_clearance: float = 1.0,
    skip: list[tuple[float, float]] = (),
) -> list[int]:
    """Doors and posters on the walls (thin boxes protruding 1 cm), so views along a corridor
    differ from each other as in real buildings (ViNT localises on a topological map of images).
    ``skip`` lists route arc intervals to keep free (openings)."""
    arcs = polyline_arclengths(route)
    ids = []
    for k in range(len(route) - 1):
        lo, hi = arcs[k] + corner_clearance, arcs[k + 1] - corner_clearance
        for side in (1.0, -1.0):
            s = lo + rng.uniform(0, spacing)
            while s < hi:
                is_door = rng.uniform() < 0.5
                panel_width = rng.uniform(0.8, 1.0) if is_door else rng.uniform(0.4, 0.9)
                if s + panel_width / 2 < hi and not any(
                    a - panel_width <= s <= b + panel_width for a, b in skip
                ):
                    point, heading = point_at_arclength(route, s)
                    normal = np.array([-np.sin(heading), np.cos(heading)])
                    base, top = (
                        (0.0, rng.uniform(1.9, 2.1))
                        if is_door
                        else (rng.uniform(0.8, 1.2), rng.uniform(1.5, 1.9))
                    )
                    color = hsv_color(rng.uniform(0, 1), rng.uniform(0.1, 0.8), rng.uniform(0.2, 0.9))
                    pattern = (
                        PATTERN_PLAIN
                        if is_door
                        else int(rng.choice([PATTERN_NOISE, PATTERN_STRIPES, PATTERN_BANDS]))
                    )
                    appearance = Appearance(
                        color,
                        pattern,
                        scale=rng.uniform(0.05, 0.3),
                        contrast=rng.uniform(0.1, 0.5),
                        seed=random_seed(rng),
                    )
                    ids.append(
                        world.add_box(
                            point + side * normal * (width / 2),
                            (panel_width / 2, 0.01),
                            heading,
                            top,
                            base=base,
                            kind=KIND_WALL,
                            appearance=appearance,
                        )
                    )
                s += panel_width + rng.uniform(0.5, 1.0) * spacing
    return ids


def box_extents(half: np.ndarray, relative_yaw: float) -> tuple[float, float]:
    """Half extents of a rotated box along and across the route direction."""
    c, s = abs(np.cos(relative_yaw)), abs(np.sin(relative_yaw))
    return half[0] * c + half[1] * s, half[0] * s + half[1] * c


def place_route_boxes(
    world: World,
    rng: np.random.Generator,
    route: np.ndarray,
    width: float,
    count: int,
    intervals: list[tuple[float, float]],
    *,
    ood: bool,
    min_gap: float = MIN_GAP,
    min_spacing: float = MIN_BOX_SPACING,
    slalom_gap: float = SLALOM_GAP,
) -> list[int]:
    """Place ``count`` obstacle boxes at random route arc lengths inside ``intervals`` (at least
    ``min_spacing`` apart), each on a random side at a random lateral offset that leaves a free gap
    >= ``min_gap`` beside it. Consecutive boxes less than ``slalom_gap`` apart along the route (face
    to face) must leave one common straight channel of ``min_gap``; farther apart, the robot may
    weave between them. Fewer boxes are placed if the intervals cannot hold ``count``."""
    lengths = np.array([b - a for a, b in intervals])
    capacity = int(np.sum(np.floor(np.maximum(lengths, 0) / min_spacing) + (lengths >= 0)))
    count = min(count, capacity)
    if count <= 0:
        return []
    # Distribute boxes over the intervals in proportion to length, then stick-break inside each
    # interval: sorted uniform offsets in the slack plus i * spacing gives random positions with
    # guaranteed spacing.
    per_interval = np.zeros(len(intervals), dtype=int)
    for _ in range(count):
        room = np.floor(lengths / min_spacing) + 1 - per_interval
        weights = np.where(room > 0, np.maximum(lengths, 1e-3), 0.0)
        per_interval[rng.choice(len(intervals), p=weights / weights.sum())] += 1
    arcs = []
    for (a, b), n in zip(intervals, per_interval):
        if n:
            slack = (b - a) - (n - 1) * min_spacing
            arcs.extend(a + np.sort(rng.uniform(0, slack, n)) + np.arange(n) * min_spacing)
    ids = []
    half_width = width / 2
    previous = None  # (arc, along extent, occupied lateral interval) of the last box placed
    for s in arcs:
        point, heading = point_at_arclength(route, s)
        normal = np.array([-np.sin(heading), np.cos(heading)])
        half = np.array([rng.uniform(0.12, 0.22), rng.uniform(0.12, 0.22)])  # 0.24-0.44 m boxes
        relative_yaw = rng.uniform(-0.5, 0.5)
        along, across = box_extents(half, relative_yaw)
        limit = max(half_width - across, 0.0)
        clear = None if previous is None else (s - previous[0]) - (along + previous[1])
        for attempt in range(100):
            # A random side per box, anywhere from the wall to the centreline, so consecutive
            # boxes on opposite sides make the robot weave (the paper's consecutive avoidance).
            if previous is None or attempt < 60:
                side = float(rng.choice((-1.0, 1.0)))
            else:
                side = 1.0 if previous[2][0] + previous[2][1] > 0 else -1.0
            lateral = side * rng.uniform(0.0, limit)
            occupied = (lateral - across, lateral + across)
            if max(half_width - occupied[1], occupied[0] + half_width) < min_gap:
                continue
            if clear is not None and clear < slalom_gap:
                # Too close to weave between: both must leave one straight channel of min_gap.
                union = (min(occupied[0], previous[2][0]), max(occupied[1], previous[2][1]))
                if max(half_width - union[1], union[0] + half_width) < min_gap:
                    continue
            break
        else:  # against the previous box's wall side: its free side stays free
            side = 1.0 if previous is None or previous[2][0] + previous[2][1] > 0 else -1.0
            lateral = side * limit
        previous = (s, along, (lateral - across, lateral + across))
        ids.append(
            world.add_box(
                point + lateral * normal,
                half,
                heading + relative_yaw,
                rng.uniform(0.2, 0.5),
                kind=KIND_BOX,
                appearance=sample_box_appearance(rng, ood),
                ood=ood,
            )
        )
    return ids


def route_from_segments(lengths, turns) -> np.ndarray:
    """Polyline from the origin heading +x: ``lengths[i]`` metres, then turn ``turns[i]`` radians
    (positive = left) before the next segment."""
    points = [np.zeros(2)]
    heading = 0.0
    for i, length in enumerate(lengths):
        points.append(points[-1] + length * np.array([np.cos(heading), np.sin(heading)]))
        if i < len(turns):
            heading += turns[i]
    return np.round(np.array(points), 12)


def add_doorway(
    world: World,
    route,
    width: float,
    arc: float,
    door_width: float,
    appearance: Appearance,
    thickness: float = 0.15,
) -> None:
    """Two wall stubs across the corridor at route arc ``arc`` leaving a centred ``door_width`` gap."""
    point, heading = point_at_arclength(route, arc)
    normal = np.array([-np.sin(heading), np.cos(heading)])
    stub = (width - door_width) / 2
    for side in (-1.0, 1.0):
        center = point + side * normal * (door_width / 2 + stub / 2)
        world.add_box(
            center, (thickness / 2, stub / 2), heading, WALL_HEIGHT, kind=KIND_WALL, appearance=appearance
        )
