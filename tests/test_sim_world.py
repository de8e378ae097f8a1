"""Layouts against the paper's environments, box placement rules and the dynamic obstacles."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from lerobot_safernav.sim.world.appearance import saturation_of
from lerobot_safernav.sim.world.corridor import MIN_BOX_SPACING, MIN_GAP
from lerobot_safernav.sim.world.geometry import (
    nearest_box,
    nearest_point_on_rect,
    point_at_arclength,
    points_to_rect_distance,
    polyline_arclengths,
    project_to_polyline,
)
from lerobot_safernav.sim.world.layouts import (
    cy_layout,
    make_layout,
    min_lateral_gap,
    random_layout,
    te_layout,
)
from lerobot_safernav.sim.world.scene import (
    KIND_BOX,
    KIND_ROBOT,
    KIND_WALL,
    OOD_BOX_PATTERNS,
    OOD_MIN_SATURATION,
    TRAIN_BOX_PATTERNS,
    TRAIN_MAX_SATURATION,
)


def turn_signs(route: np.ndarray) -> list[int]:
    """+1 for each left turn, -1 for each right turn along a polyline."""
    d = np.diff(route, axis=0)
    return [int(np.sign(a[0] * b[1] - a[1] * b[0])) for a, b in zip(d[:-1], d[1:])]


def wall_clearance(layout, arcs) -> np.ndarray:
    """Distance from centreline points to the nearest wall box."""
    points, _ = point_at_arclength(layout.route, np.asarray(arcs))
    walls = [b for b in layout.world.boxes if b.kind == KIND_WALL]
    return np.min([points_to_rect_distance(points, b.center, b.half_size, b.yaw) for b in walls], axis=0)


def obstacle_arcs(layout) -> np.ndarray:
    return np.array(
        [project_to_polyline(layout.route, layout.world.box(i).center)[0] for i in layout.obstacle_ids]
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_te_matches_the_paper(seed):
    layout = te_layout(seed)
    assert layout.route_length == pytest.approx(15.3)
    assert layout.width == pytest.approx(1.78) and layout.doorway_width == pytest.approx(0.8)
    assert turn_signs(layout.route) == [-1, -1], "two 90 degree right turns"
    assert len(layout.obstacle_ids) == 8
    corners = polyline_arclengths(layout.route)
    arcs = obstacle_arcs(layout)
    assert np.all((arcs > corners[1]) & (arcs < corners[2])), "all boxes on the straight between the turns"
    # Free width: centreline points away from corners, boxes and the doorway are width/2 from the
    # walls (door and poster panels protrude 1 cm).
    clear = wall_clearance(layout, np.linspace(corners[1] + 1.5, corners[2] - 1.5, 15))
    assert np.all(np.abs(clear - 1.78 / 2) <= 0.0105)
    # The doorway: the centreline point 1 m before the goal is 0.4 m from the door stubs.
    assert wall_clearance(layout, [layout.route_length - 1.0])[0] == pytest.approx(0.4, abs=1e-9)
    assert layout.ood and all(layout.world.box(i).ood for i in layout.obstacle_ids)


@pytest.mark.parametrize("seed", [0, 1])
def test_cy_matches_the_paper(seed):
    layout = cy_layout(seed)
    assert layout.route_length == pytest.approx(24.5) and layout.width == pytest.approx(1.7)
    assert turn_signs(layout.route) == [-1, 1], "a right turn then a left turn"
    assert len(layout.obstacle_ids) == 13
    corners = polyline_arclengths(layout.route)
    arcs = obstacle_arcs(layout)
    assert np.all((arcs > corners[1]) & (arcs < corners[2]))
    clear = wall_clearance(layout, np.linspace(corners[1] + 1.5, 11.0, 10))
    assert np.all(np.abs(clear - 1.7 / 2) <= 0.0105)


@pytest.mark.parametrize("make", [te_layout, cy_layout])
def test_boxes_leave_a_passable_gap_and_are_spaced(make):
    for seed in range(5):
        layout = make(seed, verify=False)  # the placement rules alone, before the planner's check
        gaps = [min_lateral_gap(layout, i) for i in layout.obstacle_ids]
        assert min(gaps) >= MIN_GAP - 1e-9
        arcs = np.sort(obstacle_arcs(layout))
        assert np.diff(arcs).min() >= MIN_BOX_SPACING - 1e-6


def test_test_boxes_look_unlike_training_boxes():
    test_layouts = [te_layout(s, verify=False) for s in range(3)]
    test_boxes = [layout.world.box(i) for layout in test_layouts for i in layout.obstacle_ids]
    train_layouts = [random_layout(s) for s in range(20)]
    train_boxes = [layout.world.box(i) for layout in train_layouts for i in layout.obstacle_ids]
    assert len(train_boxes) > 50
    assert all(saturation_of(b.appearance.color) >= OOD_MIN_SATURATION for b in test_boxes)
    assert all(b.appearance.pattern in OOD_BOX_PATTERNS for b in test_boxes)
    assert all(saturation_of(b.appearance.color) <= TRAIN_MAX_SATURATION for b in train_boxes)
    assert all(b.appearance.pattern in TRAIN_BOX_PATTERNS and not b.ood for b in train_boxes)
    assert not set(OOD_BOX_PATTERNS) & set(TRAIN_BOX_PATTERNS)


def test_random_layouts_cover_the_training_ranges():
    layouts = [random_layout(s) for s in range(40)]
    lengths = np.array([lay.route_length for lay in layouts])
    widths = np.array([lay.width for lay in layouts])
    turns = np.array([lay.num_turns for lay in layouts])
    boxes = np.array([len(lay.obstacle_ids) for lay in layouts])
    assert lengths.min() >= 8.0 - 1e-9 and lengths.max() <= 25.0 + 1e-9 and np.ptp(lengths) > 8
    assert widths.min() >= 1.5 and widths.max() <= 2.2
    assert set(turns) == {0, 1, 2}
    assert boxes.min() >= 0 and boxes.max() <= 13 and len(set(boxes)) > 5
    for lay in layouts:
        assert set(np.abs(np.diff(np.degrees(np.arctan2(*np.diff(lay.route, axis=0).T[::-1]))) % 180)) <= {
            90.0
        }
        assert all(min_lateral_gap(lay, i) >= MIN_GAP - 1e-9 for i in lay.obstacle_ids)
    assert all(len(random_layout(s, obstacles=False).obstacle_ids) == 0 for s in range(5))
    # Same seed, same layout.
    a, b = random_layout(7), random_layout(7)
    assert np.array_equal(a.world.arrays.centers, b.world.arrays.centers) and np.array_equal(a.route, b.route)


def test_corner_appear_robot_waits_then_enters_the_path():
    layout = make_layout("cy-corner_appear", 0)
    dyn, world = layout.dynamic, layout.world
    assert world.box(dyn.object_id).kind == KIND_ROBOT and not layout.obstacle_ids
    dyn.reset(world)
    ego_far, _ = point_at_arclength(layout.route, dyn.trigger_arc - 1.0)
    for t in np.arange(0, 10, 0.25):
        center, _ = dyn.update(world, t, (*ego_far, 0.0))
    assert np.allclose(center, dyn.start), "no motion before the ego robot comes close"
    _, lateral_start = project_to_polyline(layout.route, dyn.start)
    assert lateral_start > layout.width / 2, "it starts hidden in the side corridor"
    ego_near, _ = point_at_arclength(layout.route, dyn.trigger_arc + 0.1)
    centers = [dyn.update(world, 10 + t, (*ego_near, 0.0))[0] for t in np.arange(0, 20, 0.25)]
    steps = np.linalg.norm(np.diff(centers, axis=0), axis=1)
    assert steps.max() <= dyn.speed * 0.25 + 1e-9
    assert (
        np.allclose(centers[-1], dyn.stop)
        and abs(project_to_polyline(layout.route, dyn.stop)[1]) <= 0.15 + 1e-9
    )
    assert np.allclose(world.box(dyn.object_id).center, dyn.stop), "the world sees the moved box"


def test_front_approach_robot_drives_head_on_and_stops_before_the_ego():
    layout = make_layout("cy-front_approach", 1)
    dyn, world = layout.dynamic, layout.world
    dyn.reset(world)
    ego_arc = 10.0  # waiting on the straight, past the trigger point
    ego_xy, heading = point_at_arclength(layout.route, ego_arc)
    arcs = []
    for t in np.arange(0, 120, 0.25):
        center, yaw = dyn.update(world, t, (*ego_xy, heading))
        arcs.append(project_to_polyline(layout.route, center)[0])
    assert np.all(np.diff(arcs) <= 1e-9), "it only comes towards the ego robot"
    assert arcs[-1] - ego_arc == pytest.approx(dyn.stop_gap, abs=dyn.speed * 0.25 + 1e-6)
    assert abs(np.cos(yaw - heading) + 1) < 1e-9, "facing the ego robot"
    # Replaying the same ego trajectory gives the same motion.
    dyn.reset(world)
    again = [
        project_to_polyline(layout.route, dyn.update(world, t, (*ego_xy, heading))[0])[0]
        for t in np.arange(0, 120, 0.25)
    ]
    assert np.allclose(arcs, again)


def test_world_kinds_and_ids():
    layout = te_layout(0)
    kinds = layout.world.kind_of_ids(np.array([-1, 0, *layout.obstacle_ids]))
    assert kinds[0] == -1 and kinds[1] == 0 and np.all(kinds[2:] == KIND_BOX)
    assert [b.object_id for b in layout.world.boxes] == list(range(1, len(layout.world.boxes) + 1))


def test_nearest_point_on_rect_matches_the_distance_and_a_dense_sampling():
    rng = np.random.default_rng(0)
    center, half, yaw = np.array([1.0, -2.0]), np.array([0.4, 0.15]), 0.7
    u, v = np.meshgrid(np.linspace(-1, 1, 401), np.linspace(-1, 1, 401))
    local = np.stack([u.ravel() * half[0], v.ravel() * half[1]], axis=1)
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    samples = center + local @ rot.T
    for point in rng.uniform(-1.5, 1.5, size=(20, 2)) + center:
        nearest = nearest_point_on_rect(point, center, half, yaw)
        expected = points_to_rect_distance(point[None], center, half, yaw)[0]
        assert np.linalg.norm(point - nearest) == pytest.approx(expected, abs=1e-9)
        assert np.linalg.norm(samples - point, axis=1).min() == pytest.approx(expected, abs=3e-3)


def test_nearest_box_is_the_box_at_the_smallest_footprint_distance():
    boxes = [
        SimpleNamespace(center=np.array([0.0, 0.0, 0.5]), half_size=np.array([1.0, 0.1, 0.5]), yaw=0.0),
        SimpleNamespace(
            center=np.array([3.0, 0.0, 0.5]), half_size=np.array([0.1, 1.0, 0.5]), yaw=math.pi / 2
        ),
    ]
    points = np.array([[0.0, 0.5], [3.0, 0.2], [1.95, 0.0], [-1.5, 3.0]])
    # the second box turned by 90 degrees reaches x 2.0 .. 4.0: (1.95, 0) is 0.05 from it, 0.95 from the first
    assert nearest_box(points, boxes).tolist() == [0, 1, 1, 0]
    assert nearest_box(np.array([[1.5, 0.0]]), boxes).tolist() == [0]  # 0.5 from both: the first
