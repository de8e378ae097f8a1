"""The planner's named error and the re-planning tracker (the import graph: ``test_import_graph.py``)."""

import numpy as np
import pytest

from lerobot_safernav.sim.world.camera import get_robot
from lerobot_safernav.sim.world.expert import ReplanningTracker
from lerobot_safernav.sim.world.planning import NoPathError, clearance_map, inflation_radius, plan_path
from lerobot_safernav.sim.world.scene import KIND_BOX, KIND_WALL, Appearance, World


def closed_corridor() -> World:
    """A 1.5 m wide corridor from x = 0 to 6 m along +x, closed at both ends."""
    wall = Appearance((0.8, 0.8, 0.8))
    world = World(Appearance((0.5, 0.5, 0.5)))
    for y in (-0.8, 0.8):
        world.add_box((3.0, y), (3.2, 0.05), 0.0, 2.5, kind=KIND_WALL, appearance=wall)
    for x in (-0.15, 6.15):
        world.add_box((x, 0.0), (0.05, 0.85), 0.0, 2.5, kind=KIND_WALL, appearance=wall)
    return world


START, GOAL = np.array([0.5, 0.0]), np.array([5.5, 0.0])


def test_plan_path_raises_no_path_error_for_a_blocked_corridor():
    world = closed_corridor()
    assert len(plan_path(world, START, GOAL)) > 0
    # a box across the corridor's whole width halfway
    world.add_box((3.0, 0.0), (0.2, 0.8), 0.0, 0.5, kind=KIND_BOX, appearance=Appearance((0.9, 0.1, 0.1)))
    with pytest.raises(NoPathError, match="no collision-free path"):
        plan_path(world, START, GOAL)
    assert issubclass(NoPathError, RuntimeError)


def test_replanning_tracker_waits_while_the_moving_box_blocks_the_way():
    world = closed_corridor()
    box_id = world.add_box(
        (3.0, 0.0), (0.2, 0.8), 0.0, 0.5, kind=KIND_BOX, appearance=Appearance((0.9, 0.1, 0.1))
    )
    spec = get_robot("robomaster")
    planner = ReplanningTracker(
        clearance_map(world, ignore_ids=[box_id]), START, GOAL, spec, inflation_radius(spec)
    )
    pose = np.array([0.4, 0.0, 0.0])
    first = planner.tracker
    planner.observe(world.box(box_id), pose[:2])  # 2.6 m away: not near enough to re-plan
    assert planner.tracker is first and not planner.waiting and planner.command(pose)[0] > 0
    pose[0] = 1.5
    planner.observe(world.box(box_id), pose[:2])  # near, across the corridor: wait
    assert planner.waiting and planner.command(pose) == (0.0, 0.0)
    world.set_box_pose(box_id, (3.0, -0.45), np.pi / 2)  # turned along the wall: the way is free again
    planner.observe(world.box(box_id), pose[:2])
    assert not planner.waiting and planner.tracker is not first and planner.command(pose)[0] > 0
    replanned = planner.tracker
    world.set_box_pose(box_id, (3.05, -0.45), np.pi / 2)  # moved 5 cm (< 10 cm): keep the plan
    planner.observe(world.box(box_id), pose[:2])
    assert planner.tracker is replanned
