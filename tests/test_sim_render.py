"""The raycaster against projective geometry: masks, depth and rays in scenes with known answers."""

import numpy as np
import pytest

from lerobot_safernav.sim.world.camera import ROBOTS, CameraModel
from lerobot_safernav.sim.world.geometry import point_at_arclength
from lerobot_safernav.sim.world.layouts import cy_layout, te_layout
from lerobot_safernav.sim.world.render import (
    Renderer,
    box_azimuth_intervals,
    cast_boxes,
    cast_boxes_windowed,
    render_frame,
    rotate_rays_to_world,
)
from lerobot_safernav.sim.world.scene import FLOOR_ID, KIND_BOX, KIND_WALL, SKY_ID, Appearance, World


def empty_world(ceiling=None) -> World:
    return World(Appearance((0.5, 0.5, 0.5)), ceiling_height=ceiling)


def row_of(y_img: float, focal: float, height: int) -> float:
    """Continuous row coordinate of a normalised image y (down) for a centred principal point."""
    return height / 2 + focal * y_img


@pytest.mark.parametrize(
    "size, x_offset, robot_pose",
    [
        ((64, 85), 0.0, (0.0, 0.0, 0.0)),
        ((120, 160), 0.0, (0.0, 0.0, 0.0)),
        ((64, 85), 0.07, (3.0, -1.0, 2.2)),
        ((64, 85), -0.06, (-1.0, 4.0, -0.9)),
    ],
)
def test_box_straight_ahead_covers_the_projected_rectangle(size, x_offset, robot_pose):
    height, width = size
    camera = CameraModel(hfov_deg=90.0, height_m=0.25, x_offset_m=x_offset)
    distance, box_width, box_height, box_depth = 2.0, 0.6, 0.6, 0.4  # distance from the camera
    world = empty_world()
    x, y, yaw = robot_pose
    ahead = x_offset + distance + box_depth / 2  # box centre, straight ahead of the robot
    box_id = world.add_box(
        (x + ahead * np.cos(yaw), y + ahead * np.sin(yaw)),
        (box_depth / 2, box_width / 2),
        yaw,
        box_height,
        kind=KIND_BOX,
        appearance=Appearance((1, 0, 0)),
    )
    frame = Renderer(camera, height, width).render(world, robot_pose)
    f = camera.focal_px(width)
    # The front face spans |y| <= w/2 at x = d, z in [0, h]: columns |u| <= f w / (2 d), rows from the
    # top edge (above the horizon, box taller than the camera) to the bottom edge on the floor.
    col_lo, col_hi = width / 2 - f * box_width / 2 / distance, width / 2 + f * box_width / 2 / distance
    row_top = row_of(-(box_height - camera.height_m) / distance, f, height)
    row_bottom = row_of(camera.height_m / distance, f, height)
    rows, cols = np.nonzero(frame.object_id == box_id)
    assert abs(cols.min() - col_lo) <= 1 and abs(cols.max() + 1 - col_hi) <= 1
    assert abs(rows.min() - row_top) <= 1 and abs(rows.max() + 1 - row_bottom) <= 1
    # Pixel centres strictly inside the predicted rectangle are the box; strictly outside it are not.
    jj, ii = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    inside = (jj > col_lo) & (jj < col_hi) & (ii > row_top) & (ii < row_bottom)
    assert np.array_equal(frame.object_id == box_id, inside)
    # The mask is the floor in front of and beside the box, never the box.
    below_horizon = ii > height / 2
    assert np.array_equal(frame.traversable, below_horizon & ~inside)
    # The camera's own projection of the box corners agrees with the rendered rectangle.
    corners = camera.project(
        np.array(
            [[x_offset + distance, box_width / 2, box_height], [x_offset + distance, -box_width / 2, 0.0]]
        ),
        height,
        width,
    )
    assert np.allclose(corners[:, 0], [col_lo, col_hi]) and np.allclose(corners[:, 1], [row_top, row_bottom])


@pytest.mark.parametrize("pitch_deg", [0.0, 8.0, 15.0])
def test_floor_only_rows_below_the_horizon_are_traversable(pitch_deg):
    height, width = 64, 85
    camera = CameraModel(hfov_deg=120.0, height_m=0.24, pitch_deg=pitch_deg)
    frame = Renderer(camera, height, width).render(empty_world(), (1.0, -2.0, 0.7))
    # A ray through normalised image y has world z = -sin(p) - y cos(p): the horizon is y = -tan(p).
    horizon_row = row_of(-np.tan(np.radians(pitch_deg)), camera.focal_px(width), height)
    per_row = frame.traversable.mean(axis=1)
    assert set(np.unique(per_row)) <= {0.0, 1.0}, "each row is all floor or all sky"
    first_floor_row = int(np.argmax(per_row == 1.0))
    assert abs(first_floor_row - horizon_row) <= 1
    assert per_row[:first_floor_row].sum() == 0 and per_row[first_floor_row:].all()
    assert np.array_equal(frame.object_id == FLOOR_ID, frame.traversable)
    assert np.all(frame.object_id[~frame.traversable] == SKY_ID) and np.all(
        np.isinf(frame.depth[~frame.traversable])
    )


def test_floor_depth_equals_the_analytic_range():
    height, width = 64, 85
    camera = CameraModel(hfov_deg=90.0, height_m=0.3)
    frame = Renderer(camera, height, width).render(empty_world(ceiling=2.5), (0.0, 0.0, 0.0))
    f = camera.focal_px(width)
    for i, j in [(40, 42), (63, 0), (33, 84), (50, 10)]:
        x_img, y_img = (j + 0.5 - width / 2) / f, (i + 0.5 - height / 2) / f
        # Pinhole, no pitch: the ray (1, -x, -y) hits z = 0 at t = h / y; range = t * |(1, x, y)|.
        expected_range = camera.height_m / y_img * np.sqrt(1 + x_img**2 + y_img**2)
        assert frame.depth[i, j] == pytest.approx(expected_range, rel=1e-5)
        optical_axis_depth = frame.depth[i, j] * camera.off_axis_cosines(height, width)[i, j]
        assert optical_axis_depth == pytest.approx(camera.height_m / y_img, rel=1e-5)
    # The ceiling at 2.5 m: rows above the horizon hit it at range (2.5 - h) / sin(elevation).
    i, j = 5, 42
    y_img = (i + 0.5 - height / 2) / f
    expected = (2.5 - camera.height_m) / -y_img * np.sqrt(1 + ((j + 0.5 - width / 2) / f) ** 2 + y_img**2)
    assert frame.depth[i, j] == pytest.approx(expected, rel=1e-5) and frame.object_id[i, j] == SKY_ID


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_rays_and_projection_invert_each_other(robot):
    camera = ROBOTS[robot].camera
    height, width = 64, 85
    rays = camera.ray_directions(height, width)
    assert np.allclose(np.linalg.norm(rays, axis=-1), 1.0)
    origin = np.array([camera.x_offset_m, 0.0, camera.height_m])
    pixels = camera.project(origin + 3.0 * rays, height, width)
    jj, ii = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    assert np.allclose(pixels[..., 0], jj, atol=1e-6) and np.allclose(pixels[..., 1], ii, atol=1e-6)
    # The horizontal field of view: the outermost pixel edges on the middle row look hfov/2 sideways.
    edge = camera.project(
        origin
        + np.array([[np.cos(np.radians(camera.hfov_deg / 2)), np.sin(np.radians(camera.hfov_deg / 2)), 0.0]]),
        height,
        width,
    )
    assert edge[0, 0] == pytest.approx(0.0, abs=1e-6)


def test_fisheye_is_equidistant():
    camera = ROBOTS["locobot"].camera
    height, width = 64, 85
    rays = camera.ray_directions(height, width)
    f = camera.focal_px(width)
    jj, ii = np.meshgrid(np.arange(width) + 0.5 - width / 2, np.arange(height) + 0.5 - height / 2)
    off_axis = np.arccos(np.clip(rays[..., 0], -1, 1))  # optical axis = +x (no pitch)
    assert np.allclose(off_axis, np.hypot(jj, ii) / f, atol=1e-9)
    assert off_axis.max() > np.pi / 2, "corner rays of a 170 degree fisheye look backwards"


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_windowed_caster_equals_brute_force(robot):
    layout = cy_layout(3)
    renderer = Renderer(ROBOTS[robot].camera, 48, 64)
    rng = np.random.default_rng(0)
    along_route = [
        [*point_at_arclength(layout.route, s)[0] + rng.uniform(-0.5, 0.5, 2), rng.uniform(-np.pi, np.pi)]
        for s in rng.uniform(0, 24, 12)
    ]
    for pose in [[4.0, -3.0, -np.pi / 2 + 0.3], [3.6, -9.0, -np.pi / 2 - 0.6], [1.0, 0.0, 2.5], *along_route]:
        origin, yaw = np.array([pose[0], pose[1], renderer.camera.height_m]), pose[2]
        origin[:2] += renderer.camera.x_offset_m * np.array([np.cos(yaw), np.sin(yaw)])
        dirs = rotate_rays_to_world(renderer.robot_rays_by_column, yaw)
        t_fast, i_fast, _ = (
            a.reshape(-1) for a in cast_boxes_windowed(origin, dirs, renderer.rays, layout.world.arrays, yaw)
        )
        t_ref, i_ref, _ = cast_boxes(origin, dirs.reshape(-1, 3), layout.world.arrays)
        assert np.array_equal(np.isfinite(t_fast), np.isfinite(t_ref))
        hit = np.isfinite(t_ref)
        assert np.allclose(t_fast[hit], t_ref[hit], rtol=1e-5)
        # Different boxes only where two walls are hit at the same range (coplanar overlapping wall
        # ends, whose order of testing breaks the tie).
        differ = i_fast != i_ref
        assert np.all(np.abs(t_fast[differ] - t_ref[differ]) < 1e-4)
        kinds = layout.world.arrays.kinds
        assert np.all(kinds[i_fast[differ]] == KIND_WALL) and np.all(kinds[i_ref[differ]] == KIND_WALL)


def test_box_azimuth_interval_through_the_back():
    world = empty_world()
    world.add_box((-1.0, -0.3), (0.3, 0.5), 0.0, 1.0, kind=KIND_BOX, appearance=world.floor)
    low, high = box_azimuth_intervals(world.arrays, np.zeros(3), 0.0)
    # Corners at azimuths atan2(0.2, -0.7) (the lowest above +pi/2) ... atan2(-0.8, -0.7) (the
    # highest below -pi/2): the box covers [2.864, pi] U [-pi, -2.290].
    assert low[0] == pytest.approx(np.arctan2(0.2, -0.7)) and high[0] == pytest.approx(np.arctan2(-0.8, -0.7))
    low, high = box_azimuth_intervals(world.arrays, np.zeros(3), np.pi)  # facing it: no wrap
    assert low[0] == pytest.approx(np.arctan2(-0.2, 0.7)) and high[0] == pytest.approx(np.arctan2(0.8, 0.7))


def test_mask_is_exactly_first_hit_floor_in_a_corridor():
    layout = te_layout(0)
    for robot in sorted(ROBOTS):
        frame = Renderer(ROBOTS[robot].camera).render(layout.world, (2.5, -4.0, -np.pi / 2))
        assert frame.rgb.shape == (64, 85, 3) and frame.rgb.dtype == np.uint8
        assert frame.depth.dtype == np.float32 and frame.object_id.shape == (64, 85)
        assert np.array_equal(frame.traversable, frame.object_id == FLOOR_ID)
        assert 0.2 < frame.traversable.mean() < 0.7
        assert np.isin(layout.obstacle_ids, frame.object_id).any(), "boxes ahead are visible"
        # Box pixels are never floor, and a closed corridor with a ceiling has no sky.
        assert np.all(np.isfinite(frame.depth))


def test_rendering_is_deterministic_and_noise_is_seeded():
    layout = cy_layout(1)
    renderer = Renderer(ROBOTS["robomaster"].camera)
    a, b = renderer.render(layout.world, layout.start_pose), renderer.render(layout.world, layout.start_pose)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    c = render_frame(layout.world, "robomaster", layout.start_pose)  # cached renderer, same frame
    assert np.array_equal(a.rgb, c.rgb) and np.array_equal(a.object_id, c.object_id)
    noisy = renderer.render(layout.world, layout.start_pose, noise_std=4.0, rng=np.random.default_rng(0))
    again = renderer.render(layout.world, layout.start_pose, noise_std=4.0, rng=np.random.default_rng(0))
    assert np.array_equal(noisy.rgb, again.rgb) and not np.array_equal(noisy.rgb, a.rgb)
    assert np.array_equal(noisy.traversable, a.traversable)
