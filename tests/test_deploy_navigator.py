"""Navigator behaviour: context timing, stops (timeout, segmentation, goal), PD limits, blending."""

import numpy as np
import pytest
import torch

from lerobot_safernav.deploy.commands import (
    GOAL_REACHED,
    NO_WAYPOINT_YET,
    SEGMENTATION_MISSING,
    WAYPOINT_TIMEOUT,
    NavigatorConfig,
)
from lerobot_safernav.deploy.navigation import Topomap, pd_controller
from lerobot_safernav.deploy.navigator import Navigator
from lerobot_safernav.safety.blending import hysteresis_blend_weight, instantaneous_blend_weight
from lerobot_safernav.safety.safe_target import SafeTargetParams, analyze_obstacles
from lerobot_safernav.segmentation.base import SegmentationError
from lerobot_safernav.testing.random_policy import random_policy

H, W = 64, 85
FAR_GOAL = dict(radius=1, close_threshold=-np.inf)  # 20 nodes: never reaches the goal within a test


def frames(n, seed=0, height=H, width=W):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(n)]


def floor_mask(obstacle=False, height=H, width=W):
    mask = np.ones((height, width), dtype=bool)
    if obstacle:
        mask[52:, 10:40] = False  # near field, left (as tests/test_modeling.py)
    return mask


@pytest.fixture(scope="module")
def safernav():
    return random_policy("safernav", seed=0)


@pytest.fixture(scope="module")
def vint():
    return random_policy("vint", seed=1)


@pytest.fixture(scope="module")
def topomap():
    return Topomap(frames(20, seed=99, height=12, width=16))


def test_context_frames_are_one_training_interval_apart_by_timestamp(vint, topomap):
    navigator = Navigator(vint, topomap, config=NavigatorConfig(**FAR_GOAL))
    camera = frames(20, seed=1)
    stepped = [navigator.step(img, i / 10.0).stepped for i, img in enumerate(camera)]  # a 10 Hz camera
    times = [i / 10.0 for i, s in enumerate(stepped) if s]
    # A fixed 0.25 s grid: each slot takes the first frame at or after it.
    assert times == pytest.approx([0.0, 0.3, 0.5, 0.8, 1.0, 1.3, 1.5, 1.8])
    assert navigator.steps == 8
    assert [f.frame_id for f in navigator.history] == [2, 3, 4, 5, 6, 7]
    # after a gap longer than one interval the grid restarts at the next frame
    assert navigator.step(camera[0], 3.0).stepped
    assert not navigator.step(camera[1], 3.2).stepped
    assert navigator.step(camera[2], 3.25).stepped


def test_decisions_at_four_hz_keep_a_one_hz_context(vint, topomap):
    """decision_rate_hz = 4 x context_fps: a decision on every 0.25 s frame, the context made of the
    live frame and the decision frames 1, 2, ... s before it (the 0.2 m-per-step sim data at 0.2 m/s)."""
    navigator = Navigator(
        vint, topomap, config=NavigatorConfig(context_fps=1.0, decision_rate_hz=4.0, **FAR_GOAL)
    )
    camera = frames(30, seed=4)
    commands = [navigator.step(img, 0.25 * i) for i, img in enumerate(camera)]
    assert all(c.stepped for c in commands) and navigator.steps == 30
    assert navigator.dt == pytest.approx(0.25)  # the PD controller runs at the decision period
    assert [f.frame_id for f in navigator.context()] == [9, 13, 17, 21, 25, 29]
    early = Navigator(
        vint, topomap, config=NavigatorConfig(context_fps=1.0, decision_rate_hz=4.0, **FAR_GOAL)
    )
    for i, img in enumerate(camera[:6]):
        early.step(img, 0.25 * i)
    assert [f.frame_id for f in early.context()] == [0, 0, 0, 0, 1, 5]  # the first frame fills the history
    with pytest.raises(ValueError, match="whole multiple"):
        Navigator(vint, topomap, config=NavigatorConfig(context_fps=1.0, decision_rate_hz=2.5))


def test_frames_between_context_slots_repeat_the_last_command(vint, topomap):
    navigator = Navigator(vint, topomap, config=NavigatorConfig(**FAR_GOAL))
    first = navigator.step(frames(1, seed=2)[0], 0.0)
    held = navigator.step(frames(1, seed=3)[0], 0.1)
    assert first.stepped and not held.stepped
    assert (held.v, held.w, held.closest_node) == (first.v, first.w, first.closest_node)
    assert held.timestamp == 0.1 and held.gamma is None  # vint: no blending


def test_pd_command_matches_controller_and_limits(safernav, topomap):
    config = NavigatorConfig(max_v=0.1, max_w=0.3, **FAR_GOAL)
    navigator = Navigator(safernav, topomap, config=config)
    for i, img in enumerate(frames(4, seed=4)):
        cmd = navigator.step(img, 0.25 * i, mask=floor_mask())
        assert cmd.stepped and not cmd.stopped
        assert (cmd.v, cmd.w) == pd_controller(cmd.waypoint, dt=0.25, max_v=0.1, max_w=0.3)
        assert 0.0 <= cmd.v <= 0.1 and -0.3 <= cmd.w <= 0.3
        np.testing.assert_array_equal(cmd.waypoint, cmd.chunk[2])  # waypoint index 2 of the followed chunk


def test_waypoint_timeout_stops_the_robot(vint, topomap):
    # context every 2 s, timeout 1 s: a frame at 1.5 s brings no new waypoint
    config = NavigatorConfig(context_fps=0.5, waypoint_timeout_s=1.0, **FAR_GOAL)
    navigator = Navigator(vint, topomap, config=config)
    imgs = frames(3, seed=5)
    first = navigator.step(imgs[0], 0.0)
    assert first.stepped and first.stopped_reason is None
    same = navigator.command_at(0.9)
    assert (same.v, same.w, same.stopped_reason) == (first.v, first.w, None)
    late = navigator.command_at(1.01)
    assert (late.v, late.w, late.stopped_reason) == (0.0, 0.0, WAYPOINT_TIMEOUT)
    via_frame = navigator.step(imgs[1], 1.5)
    assert not via_frame.stepped and (via_frame.v, via_frame.w, via_frame.stopped_reason) == (
        0.0,
        0.0,
        WAYPOINT_TIMEOUT,
    )
    resumed = navigator.step(imgs[2], 2.0)  # a new waypoint lifts the stop
    assert resumed.stepped and resumed.stopped_reason is None


def test_no_waypoint_before_the_first_step(vint, topomap):
    navigator = Navigator(vint, topomap)
    cmd = navigator.command_at(0.0)
    assert (cmd.v, cmd.w, cmd.stopped_reason) == (0.0, 0.0, NO_WAYPOINT_YET)


def test_missing_mask_is_held_then_stops(safernav, topomap):
    navigator = Navigator(safernav, topomap, config=NavigatorConfig(max_mask_age_frames=2, **FAR_GOAL))
    imgs = frames(6, seed=6)
    script = [floor_mask(), None, None, None, None, floor_mask()]
    cmds = [navigator.step(img, 0.25 * i, mask=m) for i, (img, m) in enumerate(zip(imgs, script))]
    assert [c.mask_age for c in cmds] == [0, 1, 2, 3, 4, 0]
    assert [c.stopped_reason for c in cmds] == [
        None,
        None,
        None,
        SEGMENTATION_MISSING,
        SEGMENTATION_MISSING,
        None,
    ]
    assert all((c.v, c.w) == (0.0, 0.0) for c in cmds[3:5])
    assert all(c.stepped for c in cmds[:3] + cmds[5:]) and not any(c.stepped for c in cmds[3:5])
    assert navigator.command_at(1.3).stopped_reason is None  # after the fresh mask: moving again
    # held frames reused the last mask's tokens
    window = list(navigator.history)
    assert window[-2].seg_tokens is window[-3].seg_tokens is window[0].seg_tokens


def test_a_late_mask_counts_its_age(safernav, topomap):
    navigator = Navigator(safernav, topomap, config=NavigatorConfig(max_mask_age_frames=2, **FAR_GOAL))
    imgs = frames(3, seed=14)
    assert navigator.step(imgs[0], 0.0, mask=floor_mask(), mask_age=2).mask_age == 2  # still usable
    held = navigator.step(imgs[1], 0.25)  # nothing new: the late mask gets older
    assert (held.mask_age, held.stopped_reason) == (3, SEGMENTATION_MISSING)
    with pytest.raises(ValueError, match="mask_age must be >= 0"):
        navigator.step(imgs[2], 0.5, mask=floor_mask(), mask_age=-1)


def test_first_frame_without_any_mask_stops(safernav, topomap):
    navigator = Navigator(safernav, topomap)
    cmd = navigator.step(frames(1, seed=7)[0], 0.0)
    assert (cmd.v, cmd.w, cmd.stopped_reason, cmd.stepped) == (0.0, 0.0, SEGMENTATION_MISSING, False)
    assert len(navigator.history) == 0  # the frame could not enter a SAFER-Nav context
    assert navigator.command_at(0.1).stopped_reason == SEGMENTATION_MISSING


class ScriptedSegmenter:
    """Stand-in segmenter: all floor, failing on the calls listed in ``fail_on``."""

    def __init__(self, fail_on=()):
        self.fail_on, self.calls = set(fail_on), []

    def traversable_masks(self, images, keys=None):
        self.calls.append(images[0].shape)
        if len(self.calls) - 1 in self.fail_on:
            raise SegmentationError("scripted failure")
        return [np.ones(images[0].shape[:2], dtype=bool)]


def test_segmenter_runs_on_the_cropped_frame_and_failures_count_as_missing(safernav, topomap):
    segmenter = ScriptedSegmenter(fail_on={1, 2})
    navigator = Navigator(
        safernav, topomap, segmenter, config=NavigatorConfig(max_mask_age_frames=1, **FAR_GOAL)
    )
    imgs = frames(4, seed=8, height=120, width=200)  # 16:10 camera -> 160 px wide 4:3 crop
    cmds = [navigator.step(img, 0.25 * i) for i, img in enumerate(imgs)]
    assert segmenter.calls == [(120, 160, 3)] * 4
    assert [c.mask_age for c in cmds] == [0, 1, 2, 0]
    assert [c.stopped_reason for c in cmds] == [None, None, SEGMENTATION_MISSING, None]
    assert not navigator.step(imgs[0], 0.85).stepped and len(segmenter.calls) == 4  # no segmentation off-slot


def test_mask_at_camera_size_is_cropped_like_the_frame(safernav, topomap):
    navigator = Navigator(safernav, topomap, config=NavigatorConfig(**FAR_GOAL))
    mask = np.ones((120, 200), dtype=bool)
    mask[:, :20] = False  # outside the 4:3 centre crop (columns 20..179)
    mask[:, 180:] = False
    navigator.step(frames(1, seed=9, height=120, width=200)[0], 0.0, mask=mask)
    assert torch.equal(navigator.history.latest.mask, torch.ones(1, H, W))
    with pytest.raises(ValueError, match="mask must be"):
        navigator.step(frames(1)[0], 0.25, mask=np.ones((2, 3, 4, 5)))


def test_gamma_follows_the_blending_rule_with_hysteresis(safernav, topomap):
    navigator = Navigator(safernav, topomap, config=NavigatorConfig(**FAR_GOAL))
    params = SafeTargetParams.from_config(safernav.config)
    script = [False, False, True, True, False, False, False]
    gamma_prev, gammas, expected = None, [], []
    for i, (img, obstacle) in enumerate(zip(frames(len(script), seed=10), script)):
        cmd = navigator.step(img, 0.25 * i, mask=floor_mask(obstacle))
        masks = torch.stack([f.mask for f in navigator.history])[None, :, 0]
        analysis = analyze_obstacles(masks, params)
        gamma_prev = hysteresis_blend_weight(
            instantaneous_blend_weight(analysis.rho, analysis.detected, 2.0, 0.3), gamma_prev, 0.7
        )
        expected.append(gamma_prev.item())
        gammas.append(cmd.gamma)
    assert gammas == pytest.approx(expected, abs=1e-6)
    assert gammas[2:4] == pytest.approx([0.3, 0.3])
    assert gammas[4:7] == pytest.approx([0.3 * 0.7, 0.3 * 0.7**2, 0.3 * 0.7**3])
    blended = (1 - gammas[-1]) * cmd.main_chunk[:, :2] + gammas[-1] * cmd.seg_chunk[:, :2]
    np.testing.assert_allclose(cmd.chunk[:, :2], blended, atol=1e-5)


def test_goal_reached_stops_and_latches_until_reset(vint):
    two_nodes = Topomap(frames(2, seed=11, height=12, width=16))
    navigator = Navigator(vint, two_nodes, config=NavigatorConfig(close_threshold=np.inf))
    cmd = navigator.step(frames(1, seed=12)[0], 0.0)  # within threshold of node 0 or 1 -> localized at node 1
    assert (cmd.v, cmd.w, cmd.reached_goal, cmd.closest_node, cmd.stopped_reason) == (
        0.0,
        0.0,
        True,
        1,
        GOAL_REACHED,
    )
    assert cmd.stepped and cmd.waypoint is not None
    later = navigator.step(frames(1, seed=13)[0], 0.5)
    assert (later.v, later.w, later.stopped_reason, later.stepped) == (0.0, 0.0, GOAL_REACHED, False)
    assert navigator.command_at(0.6).stopped_reason == GOAL_REACHED
    navigator.reset()
    assert navigator.closest_node == 0 and not navigator.reached_goal and len(navigator.history) == 0


def test_inputs_that_cannot_be_right_are_refused(vint, topomap):
    navigator = Navigator(vint, topomap)
    navigator.step(frames(1)[0], 1.0)
    with pytest.raises(ValueError, match="before the previous frame"):
        navigator.step(frames(1)[0], 0.5)
    with pytest.raises(ValueError, match="uint8 RGB"):
        navigator.step(np.zeros((H, W), dtype=np.uint8), 2.0)
    with pytest.raises(ValueError, match="start node 25"):
        Navigator(vint, topomap, config=NavigatorConfig(start_node=25))
    with pytest.raises(ValueError, match="max_mask_age_frames"):
        NavigatorConfig(max_mask_age_frames=-1)
    with pytest.raises(TypeError, match="expected a navigation policy"):
        Navigator(object(), topomap)


def test_nomad_runs_in_the_navigator_on_its_ema_copy(topomap):
    """NoMaD in the deployment loop: its EMA weights, the diffusion head sampled once per step (for
    the followed candidate, see below), the PD command from that candidate's first trajectory."""
    from lerobot_safernav.deploy.navigator import policy_model

    nomad = random_policy("nomad", seed=2)
    assert policy_model(nomad) is nomad.ema
    config = NavigatorConfig(**FAR_GOAL)
    runs = []
    for _ in range(2):
        torch.manual_seed(0)
        navigator = Navigator(nomad, topomap, config=config)
        commands = [navigator.step(img, 0.25 * i) for i, img in enumerate(frames(4, seed=6))]
        runs.append(commands)
    for first, second in zip(*runs):
        assert first.stepped and not first.stopped
        assert first.chunk.shape == (8, 4) and np.isfinite(first.chunk).all()
        assert (first.v, first.w) == pd_controller(first.waypoint, dt=0.25, max_v=0.2, max_w=0.8)
        np.testing.assert_array_equal(first.chunk, second.chunk)  # the same noise seed, the same samples


def test_nomad_samples_trajectories_for_the_followed_candidate_only(topomap, monkeypatch):
    """NoMaD's navigate.py scores every candidate node's distance but samples its 8 trajectories for
    the followed node only; so does the navigator (with radius 4, 6 candidates at the start), for one
    navigator and for several stepped together, and each command follows those samples."""
    from lerobot_safernav.deploy.navigator import policy_model, step_navigators
    from lerobot_safernav.networks.vint_backbone import metric_waypoints

    nomad = random_policy("nomad", seed=2)
    model = policy_model(nomad)
    scored, sampled, unet_rows = [], [], []
    distance, heads, predict_noise = model.distance, model.heads, model.predict_noise

    def record_distance(z):
        scored.append(z)
        return distance(z)

    def record_heads(z, seg_tokens=None):
        out = heads(z, seg_tokens)
        sampled.append((z, out))
        return out

    def record_unet(noisy, timesteps, cond):
        unet_rows.append(noisy.shape[0])
        return predict_noise(noisy, timesteps, cond)

    monkeypatch.setattr(model, "distance", record_distance)
    monkeypatch.setattr(model, "heads", record_heads)
    monkeypatch.setattr(model, "predict_noise", record_unet)
    config = NavigatorConfig(radius=4, close_threshold=-np.inf)  # follow the nearest candidate
    navigators = [Navigator(nomad, topomap, config=config) for _ in range(2)]
    commands = step_navigators(navigators, frames(2, seed=6), [0.0, 0.0])
    samples, iters = nomad.config.num_samples, nomad.config.num_diffusion_iters
    assert unet_rows == [2 * samples] * iters  # not 2 x 6 candidates x 8 samples
    ((z_sampled, out),) = sampled
    z_all = scored[0]  # the heads score their own rows' distances after it
    assert z_all.shape[0] == 12 and z_sampled.shape[0] == 2
    spacing = nomad.config.metric_waypoint_spacing
    for k, cmd in enumerate(commands):
        assert len(cmd.distances) == 6
        followed = int(np.argmin(cmd.distances))
        torch.testing.assert_close(z_sampled[k], z_all[6 * k + followed], rtol=0, atol=0)
        np.testing.assert_allclose(cmd.chunk, metric_waypoints(out.action[k], spacing).numpy(), atol=1e-6)
        assert cmd.samples.shape == (samples, 8, 4)
    unet_rows.clear()
    navigators[0].step(frames(1, seed=7)[0], 0.25)
    assert unet_rows == [samples] * iters
