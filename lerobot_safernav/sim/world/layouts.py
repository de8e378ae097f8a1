"""Corridor layouts around a route: the paper's TE and CY (with its dynamic scenarios) and
randomized training corridors.

* :func:`te_layout`: the paper's TE, a 15.3 m route, 1.78 m wide, two 90 degree right turns
  separated by a straight holding 8 boxes, ending in a 0.8 m doorway before the goal;
* :func:`cy_layout`: the paper's CY, 24.5 m, 1.7 m wide, a 90 degree right turn, a straight with
  13 boxes, a 90 degree left turn; optionally one of the dynamic scenarios
  (``"corner_appear"``, ``"front_approach"``) with a robot-sized moving box;
* :func:`random_layout`: randomized corridors for training data (8-25 m, 1.5-2.2 m wide,
  0-2 turns of +-90 degrees, 0-13 boxes).

The walls and boxes come from :mod:`.corridor`, the looks from :mod:`.appearance`; the test
layouts re-draw their boxes until the planner (:mod:`.planning`) finds a path for the widest robot.
All layouts start at the origin heading +x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .appearance import robot_obstacle_appearance, sample_wall_appearance, sample_world
from .corridor import (
    add_corridor_walls,
    add_doorway,
    add_side_corridor,
    add_wall_landmarks,
    box_extents,
    place_route_boxes,
    route_from_segments,
)
from .dynamic import DynamicObstacle
from .geometry import point_at_arclength, polyline_arclengths, project_to_polyline
from .planning import NoPathError, plan_path
from .scene import KIND_ROBOT, Appearance, World

STRAIGHT_END_MARGIN = 0.7  # boxes of TE/CY stay this far from the straight's corners [m]

TE_SEGMENTS = (2.5, 10.0, 2.8)  # metres; sum 15.3
TE_WIDTH = 1.78
TE_DOORWAY_WIDTH = 0.8
TE_DOORWAY_BEFORE_GOAL = 1.0
TE_NUM_BOXES = 8
CY_SEGMENTS = (4.0, 15.0, 5.5)  # metres; sum 24.5
CY_WIDTH = 1.7
CY_NUM_BOXES = 13
CY_SIDE_CORRIDOR_ARC = 13.0  # route arc length [m] of the side-corridor opening on CY's straight
CY_SIDE_CORRIDOR_WIDTH = 1.0
CY_SIDE_CORRIDOR_DEPTH = 2.0
TURTLEBOT4_SIZE = (0.341, 0.339, 0.351)  # the paper's moving obstacle (L x W x H, m)


@dataclass
class Layout:
    """A corridor world with its route. ``route`` is the centreline polyline from start to goal."""

    name: str
    world: World
    route: np.ndarray  # (K, 2)
    width: float
    start_pose: np.ndarray  # (3,) x, y, yaw
    goal: np.ndarray  # (2,)
    ood: bool
    obstacle_ids: list[int]  # static obstacle boxes
    doorway_width: float | None = None
    dynamic: DynamicObstacle | None = None
    seed: int | None = None

    @property
    def route_length(self) -> float:
        return float(polyline_arclengths(self.route)[-1])

    @property
    def num_turns(self) -> int:
        return len(self.route) - 2


def _layout(
    name: str,
    rng: np.random.Generator,
    segments,
    turns,
    width: float,
    *,
    box_count: int,
    box_intervals,
    ood: bool,
    openings=(),
    seed=None,
) -> tuple[Layout, Appearance]:
    route = route_from_segments(segments, turns)
    world = sample_world(rng)
    wall_appearance = sample_wall_appearance(rng)
    add_corridor_walls(world, route, width, wall_appearance, openings=list(openings))
    add_wall_landmarks(world, rng, route, width, skip=[(s - w / 2, s + w / 2) for s, _, w in openings])
    obstacle_ids = place_route_boxes(world, rng, route, width, box_count, box_intervals, ood=ood)
    heading = float(np.arctan2(route[1, 1] - route[0, 1], route[1, 0] - route[0, 0]))
    layout = Layout(
        name=name,
        world=world,
        route=route,
        width=width,
        start_pose=np.array([route[0, 0], route[0, 1], heading]),
        goal=route[-1].copy(),
        ood=ood,
        obstacle_ids=obstacle_ids,
        seed=seed,
    )
    return layout, wall_appearance


def _as_rng(rng) -> tuple[np.random.Generator, int | None]:
    if isinstance(rng, np.random.Generator):
        return rng, None
    return np.random.default_rng(rng), (None if rng is None else int(rng))


def te_layout(rng=None, obstacles: bool = True, *, ood: bool = True, verify: bool = True) -> Layout:
    """The paper's TE: 15.3 m, 1.78 m wide, right turn, 10 m straight holding 8 boxes, right turn,
    a 0.8 m doorway 1 m before the goal. ``rng``: a Generator or an int seed. With ``verify`` the
    boxes are re-drawn until the planner finds a path for the widest robot (:func:`is_passable`)."""
    rng, seed = _as_rng(rng)
    return _first_passable(lambda: _te_once(rng, obstacles, ood, seed), obstacles and verify, "TE")


def _first_passable(build, verify: bool, name: str, attempts: int = 20) -> Layout:
    for _ in range(attempts):
        layout = build()
        if not verify or is_passable(layout):
            return layout
    raise RuntimeError(f"{name}: no passable box placement in {attempts} draws")


def is_passable(layout: Layout, robot: str = "turtlebot4") -> bool:
    """Whether the expert's planner finds a path from start to goal for ``robot`` (default the
    widest footprint of the paper, 0.341 x 0.339 m) around the static boxes."""
    ignore = [layout.dynamic.object_id] if layout.dynamic is not None else []
    try:
        plan_path(layout.world, layout.start_pose[:2], layout.goal, robot, ignore_ids=ignore)
    except NoPathError:
        return False
    return True


def _te_once(rng: np.random.Generator, obstacles: bool, ood: bool, seed) -> Layout:
    arcs = np.cumsum(TE_SEGMENTS)
    straight = (arcs[0] + STRAIGHT_END_MARGIN, arcs[1] - STRAIGHT_END_MARGIN)
    layout, wall_appearance = _layout(
        "TE",
        rng,
        TE_SEGMENTS,
        (-np.pi / 2, -np.pi / 2),
        TE_WIDTH,
        box_count=TE_NUM_BOXES if obstacles else 0,
        box_intervals=[straight],
        ood=ood,
        seed=seed,
    )
    add_doorway(
        layout.world,
        layout.route,
        TE_WIDTH,
        layout.route_length - TE_DOORWAY_BEFORE_GOAL,
        TE_DOORWAY_WIDTH,
        wall_appearance,
    )
    layout.doorway_width = TE_DOORWAY_WIDTH
    return layout


def cy_layout(
    rng=None, obstacles: bool = True, *, ood: bool = True, dynamic: str | None = None, verify: bool = True
) -> Layout:
    """The paper's CY: 24.5 m, 1.7 m wide, right turn, 15 m straight holding 13 boxes, left turn.

    The straight has a dead-end side corridor on its left at route arc 13 m (used by
    ``dynamic="corner_appear"``). ``dynamic`` adds a TurtleBot4-sized moving box:
    ``"corner_appear"`` or ``"front_approach"`` (see :class:`DynamicObstacle`); the paper replaces
    the boxes by the robot there, so pass ``obstacles=False`` for its setting. ``verify``: as in
    :func:`te_layout`.
    """
    rng, seed = _as_rng(rng)
    return _first_passable(lambda: _cy_once(rng, obstacles, ood, dynamic, seed), obstacles and verify, "CY")


def _cy_once(rng: np.random.Generator, obstacles: bool, ood: bool, dynamic: str | None, seed) -> Layout:
    arcs = np.cumsum(CY_SEGMENTS)
    straight = (arcs[0] + STRAIGHT_END_MARGIN, arcs[1] - STRAIGHT_END_MARGIN)
    opening = (CY_SIDE_CORRIDOR_ARC, 1.0, CY_SIDE_CORRIDOR_WIDTH)
    layout, wall_appearance = _layout(
        "CY",
        rng,
        CY_SEGMENTS,
        (-np.pi / 2, np.pi / 2),
        CY_WIDTH,
        box_count=CY_NUM_BOXES if obstacles else 0,
        box_intervals=[straight],
        ood=ood,
        openings=[opening],
        seed=seed,
    )
    origin, into = add_side_corridor(
        layout.world,
        layout.route,
        CY_WIDTH,
        *opening,
        depth=CY_SIDE_CORRIDOR_DEPTH,
        appearance=wall_appearance,
    )
    if dynamic is not None:
        layout.dynamic = _add_dynamic_obstacle(layout, rng, dynamic, origin, into)
        layout.name = f"CY-{dynamic}"
    return layout


def _add_dynamic_obstacle(
    layout: Layout, rng: np.random.Generator, scenario: str, origin, into
) -> DynamicObstacle:
    length, width, height = TURTLEBOT4_SIZE
    half = np.array([length / 2, width / 2])
    appearance = robot_obstacle_appearance(rng)
    if scenario == "corner_appear":
        start = origin + into * (layout.width / 2 + CY_SIDE_CORRIDOR_DEPTH - 0.3)
        stop = origin + into * rng.uniform(-0.15, 0.15)  # about the centreline: in the ego's path
        yaw = float(np.arctan2(-into[1], -into[0]))
        trigger_arc = CY_SIDE_CORRIDOR_ARC - rng.uniform(2.0, 3.0)
        speed, stop_gap = rng.uniform(0.25, 0.35), 0.0
    elif scenario == "front_approach":
        arcs = np.cumsum(CY_SEGMENTS)
        start_arc, stop_arc = arcs[1] - 0.8, arcs[0] + 2.0
        start, heading = point_at_arclength(layout.route, start_arc)
        stop, _ = point_at_arclength(layout.route, stop_arc)
        yaw = float(heading + np.pi)
        trigger_arc = rng.uniform(arcs[0] - 1.0, arcs[0] + 1.0)
        speed, stop_gap = 0.2, rng.uniform(1.2, 1.8)
    else:
        raise ValueError(
            f"unknown dynamic scenario {scenario!r}; expected 'corner_appear' or 'front_approach'"
        )
    object_id = layout.world.add_box(
        start, half, yaw, height, kind=KIND_ROBOT, appearance=appearance, ood=True
    )
    return DynamicObstacle(
        scenario=scenario,
        object_id=object_id,
        route=layout.route,
        start=np.asarray(start, dtype=np.float64),
        stop=np.asarray(stop, dtype=np.float64),
        yaw=yaw,
        speed=float(speed),
        trigger_arc=float(trigger_arc),
        stop_gap=float(stop_gap),
    )


def random_layout(
    rng=None,
    obstacles: bool = True,
    *,
    ood: bool = False,
    length_range: tuple[float, float] = (8.0, 25.0),
    width_range: tuple[float, float] = (1.5, 2.2),
    max_turns: int = 2,
    max_boxes: int = 13,
    min_segment: float = 3.0,
) -> Layout:
    """A randomized training corridor: total length in ``length_range``, width in ``width_range``,
    0..``max_turns`` turns of +-90 degrees (segments >= ``min_segment`` m so a U-shape cannot
    overlap itself), 0..``max_boxes`` boxes (training appearance unless ``ood``)."""
    rng, seed = _as_rng(rng)
    length = rng.uniform(*length_range)
    width = rng.uniform(*width_range)
    num_turns = int(rng.integers(0, max_turns + 1))
    while num_turns > 0 and length < (num_turns + 1) * min_segment:
        num_turns -= 1
    num_segments = num_turns + 1
    segments = min_segment + (length - num_segments * min_segment) * rng.dirichlet(np.ones(num_segments))
    segments = segments * (
        length / segments.sum()
    )  # a single segment shorter than min_segment keeps the length
    turns = rng.choice([-np.pi / 2, np.pi / 2], size=num_turns)
    arcs = np.concatenate([[0.0], np.cumsum(segments)])
    corner_clearance = width / 2 + 0.7
    intervals = []
    for k in range(num_segments):
        lo = arcs[k] + (1.5 if k == 0 else corner_clearance)
        hi = arcs[k + 1] - (1.2 if k == num_segments - 1 else corner_clearance)
        if hi - lo > 0:
            intervals.append((lo, hi))
    box_count = int(rng.integers(0, max_boxes + 1)) if obstacles and intervals else 0
    layout, _ = _layout(
        "random",
        rng,
        segments,
        turns,
        width,
        box_count=box_count,
        box_intervals=intervals,
        ood=ood,
        seed=seed,
    )
    return layout


LAYOUTS = {"te": te_layout, "cy": cy_layout, "random": random_layout}


def make_layout(name: str, rng=None, **kwargs) -> Layout:
    """Layout by name: ``"te"``, ``"cy"``, ``"random"``, or ``"cy-corner_appear"`` /
    ``"cy-front_approach"`` (CY without boxes plus the moving robot)."""
    key = name.lower()
    if key.startswith("cy-"):
        return cy_layout(rng, obstacles=kwargs.pop("obstacles", False), dynamic=key[3:], **kwargs)
    if key not in LAYOUTS:
        raise ValueError(
            f"unknown layout {name!r}; expected one of {sorted(LAYOUTS)} or cy-corner_appear / cy-front_approach"
        )
    return LAYOUTS[key](rng, **kwargs)


def min_lateral_gap(layout: Layout, object_id: int) -> float:
    """Largest free lateral gap beside an obstacle box (metres), measured across the corridor at the
    box's route position: what :func:`place_route_boxes` guarantees to be >= ``min_gap``."""
    box = layout.world.box(object_id)
    s, lateral = project_to_polyline(layout.route, box.center)
    _, heading = point_at_arclength(layout.route, s)
    _, across = box_extents(box.half_size, box.yaw - heading)
    half_width = layout.width / 2
    return max(half_width - (lateral + across), (lateral - across) + half_width)
