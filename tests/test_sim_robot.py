"""Unicycle kinematics, speed limits, stopping at contacts and counting collision onsets."""

import numpy as np
import pytest

from lerobot_safernav.sim.world.camera import ROBOTS
from lerobot_safernav.sim.world.robot import CollisionCounter, DiffDriveRobot, integrate_unicycle
from lerobot_safernav.sim.world.scene import KIND_BOX, KIND_WALL, Appearance, World

GREY = Appearance((0.5, 0.5, 0.5))


def world_with_box(center=(1.0, 0.0), half=(0.1, 0.5), yaw=0.0, kind=KIND_BOX) -> tuple[World, int]:
    world = World(GREY)
    return world, world.add_box(center, half, yaw, 0.4, kind=kind, appearance=GREY)


def min_separation(robot: DiffDriveRobot, world: World) -> float:
    sep, _ = robot.separations(world)
    return float(sep.min())


def test_commands_are_clipped_to_the_paper_limits():
    robot = DiffDriveRobot("robomaster", (0.0, 0.0, 0.0))
    result = robot.step(World(GREY), 1.0, 5.0, dt=0.25)
    assert (result.v, result.w) == (0.2, 0.8)
    assert result.pose[2] == pytest.approx(0.2)
    assert np.linalg.norm(result.pose[:2]) <= 0.05 + 1e-12
    result = robot.step(World(GREY), -0.5, -5.0, dt=0.25)
    assert (result.v, result.w) == (0.0, -0.8), "no reversing by default"
    assert np.allclose(result.pose[:2], robot.pose[:2]) and result.distance == 0.0
    reversing = DiffDriveRobot("robomaster", (0.0, 0.0, 0.0), min_linear_speed=-0.2)
    assert reversing.step(World(GREY), -0.5, 0.0).v == -0.2


def test_unicycle_integration_is_exact():
    robot = DiffDriveRobot("turtlebot4", (0.0, 0.0, 0.0))
    world = World(GREY)
    for _ in range(10):
        robot.step(world, 0.2, 0.0)
    assert np.allclose(robot.pose, [0.5, 0.0, 0.0])
    # v / w = 0.25 m radius: a quarter circle takes (pi/2) / 0.8 s and ends at (0.25, 0.25).
    pose = integrate_unicycle(np.zeros(3), 0.2, 0.8, (np.pi / 2) / 0.8)
    assert np.allclose(pose, [0.25, 0.25, np.pi / 2])
    robot.reset((0.0, 0.0, 0.0))
    for _ in range(8):
        result = robot.step(world, 0.2, 0.8)
    assert np.hypot(result.pose[0], result.pose[1] - 0.25) == pytest.approx(0.25)


@pytest.mark.parametrize("robot_name", sorted(ROBOTS))
def test_driving_into_a_box_stops_at_contact_and_counts_once(robot_name):
    world, box_id = world_with_box()
    robot = DiffDriveRobot(robot_name, (0.0, 0.0, 0.0))
    counter = CollisionCounter()
    half_length = ROBOTS[robot_name].length_m / 2
    for _ in range(60):  # 3 m of pushing towards a box whose face is 0.9 m ahead
        result = robot.step(world, 0.2, 0.0)
        counter.update(result.in_contact)
        assert min_separation(robot, world) >= 0.0, "never penetrates"
    assert counter.count == 1
    assert result.in_contact and result.contact_ids == [box_id] and result.blocked
    assert robot.pose[0] + half_length == pytest.approx(0.9, abs=1e-3), "stopped at the box face"


def test_backing_off_and_hitting_again_counts_two():
    world, _ = world_with_box()
    robot = DiffDriveRobot("robomaster", (0.0, 0.0, 0.0), min_linear_speed=-0.2)
    counter = CollisionCounter()
    commands = [0.2] * 30 + [-0.2] * 4 + [0.2] * 10
    for v in commands:
        counter.update(robot.step(world, v, 0.0).in_contact)
        assert min_separation(robot, world) >= 0.0
    assert counter.count == 2 and counter.onset_steps[1] > counter.onset_steps[0] + 4


@pytest.mark.parametrize("contact_model", ["stop", "slide"])
def test_grazing_a_wall_turning_away_and_back_counts_two(contact_model):
    world, _ = world_with_box(center=(2.0, 0.3), half=(3.0, 0.05), kind=KIND_WALL)  # wall face at y = 0.25
    robot = DiffDriveRobot("robomaster", (0.0, 0.0, 0.0), contact_model=contact_model)
    counter = CollisionCounter()
    trace = []

    def drive(w: float, until_contact: bool, max_steps: int = 40) -> None:
        for _ in range(max_steps):
            result = robot.step(world, 0.2, w)
            counter.update(result.in_contact)
            trace.append(result.in_contact)
            assert min_separation(robot, world) >= 0.0, "never penetrates"
            if result.in_contact == until_contact:
                return
        raise AssertionError(
            f"no {'contact' if until_contact else 'release'} within {max_steps} steps: {trace}"
        )

    drive(0.3, until_contact=True)  # veer left into the wall
    for _ in range(3):  # keep pushing: still the same contact
        counter.update(robot.step(world, 0.2, 0.3).in_contact)
    drive(-0.8, until_contact=False)  # turn away until free
    drive(0.8, until_contact=True)  # and steer back into it
    assert counter.count == 2, trace


@pytest.mark.parametrize("contact_model", ["stop", "slide"])
def test_pushing_into_a_wall_at_45_degrees_stops_or_slides(contact_model):
    world, _ = world_with_box(center=(2.0, 0.5), half=(3.0, 0.05), kind=KIND_WALL)  # wall face at y = 0.45
    robot = DiffDriveRobot("turtlebot4", (0.0, 0.0, np.pi / 4), contact_model=contact_model)
    counter = CollisionCounter()
    xs = []
    for _ in range(40):
        result = robot.step(world, 0.2, 0.0)
        counter.update(result.in_contact)
        xs.append(robot.pose[0])
        assert min_separation(robot, world) >= 0.0, "never penetrates"
    assert counter.count == 1 and result.in_contact, "one long contact, not one per step"
    progress_after_contact = xs[-1] - xs[10]
    if contact_model == "stop":
        assert progress_after_contact == pytest.approx(0.0, abs=1e-6)
    else:  # sliding keeps the velocity component along the wall: 0.2 cos 45 deg for 30 steps
        assert progress_after_contact == pytest.approx(0.2 * np.cos(np.pi / 4) * 0.25 * 29, rel=0.1)


def test_a_moving_box_pushed_into_the_robot_pushes_it_out():
    world, box_id = world_with_box(center=(3.0, 0.0), half=(0.2, 0.2))
    robot = DiffDriveRobot("turtlebot4", (0.0, 0.0, 0.0))
    world.set_box_pose(box_id, (0.3, 0.0), 0.0)  # overlaps the footprint's front by about 0.07 m
    assert min_separation(robot, world) < 0
    result = robot.step(world, 0.0, 0.0)
    assert min_separation(robot, world) >= 0.0 and result.in_contact


def test_collision_counter_counts_onsets_not_steps():
    counter = CollisionCounter()
    trace = [False, True, True, False, True, True, True, False, False, True]
    onsets = [counter.update(c) for c in trace]
    assert counter.count == 3 and counter.onset_steps == [1, 4, 9]
    assert onsets == [False, True, False, False, True, False, False, False, False, True]
    counter.reset()
    assert counter.count == 0 and counter.update(True)
