"""ViNT's PD controller, topomap localization and topomap loading (lerobot_safernav.deploy.navigation)."""

import math

import numpy as np
import pytest
from PIL import Image

from lerobot_safernav.deploy.navigation import (
    Topomap,
    candidate_window,
    chosen_candidate,
    clip_angle,
    integer_named_images,
    localize_and_choose,
    pd_controller,
    resolve_goal_node,
)

DT, MAX_V, MAX_W = 0.25, 0.2, 0.8


def pd(wp, **kw):
    return pd_controller(
        np.array(wp, dtype=float),
        dt=kw.get("dt", DT),
        max_v=kw.get("max_v", MAX_V),
        max_w=kw.get("max_w", MAX_W),
    )


def test_pd_forward_within_limits():
    v, w = pd([0.03, 0.002, 1.0, 0.0])
    assert v == pytest.approx(0.03 / DT)
    assert w == pytest.approx(math.atan(0.002 / 0.03) / DT)
    assert 0 < v < MAX_V and 0 < w < MAX_W


def test_pd_clips_linear_and_angular_speed():
    v, w = pd([0.765, 0.4, 1.0, 0.0])  # 3 steps ahead at 0.255 m: far beyond 0.2 m/s
    assert v == MAX_V
    assert w == MAX_W  # arctan(0.4/0.765)/0.25 = 1.91 rad/s clipped
    v, w = pd([0.765, -0.4, 1.0, 0.0])
    assert (v, w) == (MAX_V, -MAX_W)


def test_pd_never_reverses():
    v, w = pd([-0.05, 0.01, 1.0, 0.0])
    assert v == 0.0
    assert w == pytest.approx(math.atan(0.01 / -0.05) / DT)  # ViNT's formula, unchanged for dx < 0


def test_pd_turn_in_place_uses_heading_at_the_robot():
    v, w = pd([0.0, 0.0, math.cos(0.1), math.sin(0.1)])
    assert v == 0.0 and w == pytest.approx(0.1 / DT)
    v, w = pd([0.0, 0.0, math.cos(3.0), math.sin(3.0)])  # large heading: clipped
    assert (v, w) == (0.0, MAX_W)
    v, w = pd([0.0, 0.0, math.cos(-3.0), math.sin(-3.0)])
    assert (v, w) == (0.0, -MAX_W)
    v, w = pd([0.0, 0.0, 1.0, 0.0])
    assert (v, w) == (0.0, 0.0)


def test_pd_sideways_waypoint_turns_in_place():
    v, w = pd([0.0, 0.2, 1.0, 0.0], max_w=100.0)
    assert v == 0.0 and w == pytest.approx(math.pi / (2 * DT))
    v, w = pd([0.0, -0.2], max_w=100.0)  # (x, y) waypoints as well
    assert v == 0.0 and w == pytest.approx(-math.pi / (2 * DT))


def test_pd_below_eps_counts_as_zero():
    v, w = pd([1e-9, -1e-9, math.cos(0.05), math.sin(0.05)])
    assert v == 0.0 and w == pytest.approx(0.05 / DT)


def test_pd_rejects_bad_waypoints():
    with pytest.raises(ValueError, match="waypoint must be"):
        pd([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="not finite"):
        pd([float("nan"), 0.0])
    with pytest.raises(ValueError, match="dt must be positive"):
        pd([0.1, 0.0], dt=0.0)


def test_clip_angle_wraps_to_minus_pi_pi():
    assert clip_angle(0.5) == pytest.approx(0.5)
    assert clip_angle(2 * math.pi + 0.5) == pytest.approx(0.5)
    assert clip_angle(math.pi + 0.1) == pytest.approx(-math.pi + 0.1)
    assert clip_angle(math.pi) == pytest.approx(-math.pi)


def test_candidate_window_matches_navigate_py():
    assert candidate_window(0, 4, 20) == range(0, 6)  # 0 .. min(0+5, 20)
    assert candidate_window(10, 4, 20) == range(6, 16)  # 2r+2 nodes
    assert candidate_window(18, 4, 20) == range(14, 21)  # capped at the goal
    assert candidate_window(20, 4, 20) == range(16, 21)
    with pytest.raises(ValueError, match="radius"):
        candidate_window(0, -1, 3)


def test_localize_far_follows_nearest_node():
    wps = np.arange(4 * 5 * 4, dtype=float).reshape(4, 5, 4)
    loc = localize_and_choose(
        [9.0, 5.0, 7.0, 8.0],
        wps,
        closest_node=4,
        start=3,
        goal_node=10,
        close_threshold=3.0,
        waypoint_index=2,
    )
    assert loc.closest_node == 4  # start + argmin
    np.testing.assert_array_equal(loc.waypoint, wps[1, 2])
    assert not loc.reached_goal


def test_localize_close_moves_to_next_node():
    wps = np.arange(4 * 5 * 4, dtype=float).reshape(4, 5, 4)
    loc = localize_and_choose(
        [9.0, 2.0, 7.0, 8.0],
        wps,
        closest_node=4,
        start=3,
        goal_node=10,
        close_threshold=3.0,
        waypoint_index=2,
    )
    assert loc.closest_node == 5
    np.testing.assert_array_equal(loc.waypoint, wps[2, 2])
    # nearest is the window's last node: its own waypoint, localization capped at the goal
    loc = localize_and_choose(
        [9.0, 8.0, 7.0, 1.0], wps, closest_node=5, start=3, goal_node=6, close_threshold=3.0, waypoint_index=0
    )
    np.testing.assert_array_equal(loc.waypoint, wps[3, 0])
    assert loc.closest_node == 6 and loc.reached_goal
    assert chosen_candidate([9.0, 8.0, 7.0, 1.0], 3.0) == (3, 4)


def test_localize_rejects_inconsistent_inputs():
    wps = np.zeros((3, 5, 4))
    with pytest.raises(ValueError, match="N = 2 candidates"):
        localize_and_choose([1.0, 2.0], wps, 0, 0, 5)
    with pytest.raises(ValueError, match="waypoint index 7"):
        localize_and_choose([1.0, 2.0, 3.0], wps, 0, 0, 5, waypoint_index=7)
    with pytest.raises(ValueError, match="outside the candidate window"):
        localize_and_choose([1.0, 2.0, 3.0], wps, 9, 0, 5)


def test_goal_node_resolution():
    assert resolve_goal_node(-1, 7) == 6
    assert resolve_goal_node(3, 7) == 3
    with pytest.raises(ValueError, match="goal node 7 is outside"):
        resolve_goal_node(7, 7)


def test_topomap_folder_is_sorted_by_integer_name(tmp_path):
    for i in (0, 1, 2, 9, 10, 11):
        Image.fromarray(np.full((12, 16, 3), i, dtype=np.uint8)).save(tmp_path / f"{i}.png")
    (tmp_path / "notes.txt").write_text("ignored")
    assert [p.name for p in integer_named_images(tmp_path)] == [
        "0.png",
        "1.png",
        "2.png",
        "9.png",
        "10.png",
        "11.png",
    ]
    topomap = Topomap.from_folder(tmp_path)
    assert [int(img[0, 0, 0]) for img in topomap.images] == [0, 1, 2, 9, 10, 11]
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="has no images named"):
        Topomap.from_folder(tmp_path / "empty")


def test_topomap_from_frames_every_k_keeps_the_last_frame(tmp_path):
    frames = [np.full((8, 8, 3), i, dtype=np.uint8) for i in range(10)]
    topomap = Topomap.from_frames(frames, every=4)
    assert [int(img[0, 0, 0]) for img in topomap.images] == [0, 4, 8, 9]
    assert len(Topomap.from_frames(frames, every=3)) == 4  # 0, 3, 6, 9
    saved = Topomap.from_folder(topomap.save(tmp_path / "map"))
    assert [int(img[0, 0, 0]) for img in saved.images] == [0, 4, 8, 9]
    with pytest.raises(ValueError, match="uint8 RGB"):
        Topomap([np.zeros((8, 8), dtype=np.uint8)])
