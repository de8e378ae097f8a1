"""Obstacle analysis, safe target and hinge on hand-made masks (paper §4.4)."""

import math

import pytest
import torch

from lerobot_safernav.policies.safernav.configuration_safernav import SaferNavConfig
from lerobot_safernav.safety.safe_target import (
    SafeTargetParams,
    analyze_obstacles,
    avoidance_offset,
    band_obstacle_fractions,
    central_columns,
    directional_hinge,
    free_space_difference,
    ground_truth_speed,
    headings_along_path,
    multi_band_obstacle_detected,
    obstacle_loss_weight,
    perspective_obstacle_ratio,
    perspective_row_weights,
    safe_target,
    safe_target_actions,
)

H, W, T = 64, 85, 6
PARAMS = SafeTargetParams.from_config(SaferNavConfig())  # the paper's defaults; region_start 0.5


def free_frames(batch=1):
    return torch.ones(batch, T, H, W)


def straight_actions(batch=1, step=1.0):
    x = torch.arange(1, 6, dtype=torch.float32) * step
    actions = torch.stack([x, torch.zeros(5), torch.ones(5), torch.zeros(5)], dim=-1)
    return actions.expand(batch, 5, 4).clone()


def test_perspective_weights_bottom_over_top_is_e_cubed():
    weights = perspective_row_weights(64, 3.0)
    assert weights[0].item() == pytest.approx(1.0)
    assert (weights[-1] / weights[0]).item() == pytest.approx(math.exp(3.0 * 63 / 64), rel=1e-5)
    # "roughly 20x": e^3 = 20.09
    assert 19.0 < (weights[-1] / weights[0]).item() < 20.1
    assert torch.all(weights[1:] > weights[:-1])


def test_obstacle_ratio_weights_near_rows_more():
    bottom = torch.zeros(1, 32, 10)
    bottom[:, -4:] = 1.0
    top = torch.zeros(1, 32, 10)
    top[:, :4] = 1.0
    w = perspective_row_weights(32)
    assert perspective_obstacle_ratio(bottom).item() == pytest.approx(
        (w[-4:].sum() / w.sum()).item(), rel=1e-6
    )
    assert perspective_obstacle_ratio(bottom) > 5 * perspective_obstacle_ratio(top)
    # region_start 0.5 ignores the top half entirely
    assert perspective_obstacle_ratio(top, region_start=0.5).item() == 0.0


def test_per_sample_weight_within_one_and_three():
    masks = (torch.rand(200, H, W) > torch.rand(200, 1, 1)).float()
    weight = obstacle_loss_weight(perspective_obstacle_ratio(masks))
    assert weight.min() >= 1.0 and weight.max() <= 3.0
    assert obstacle_loss_weight(torch.tensor([0.0, 1.0])).tolist() == [1.0, 3.0]
    assert obstacle_loss_weight(perspective_obstacle_ratio(torch.ones(1, H, W))).item() == pytest.approx(3.0)


def test_central_columns_cover_fraction():
    cols = central_columns(85, 0.6)
    assert cols.stop - cols.start == 51 and cols.start == 17
    cols = central_columns(85, 0.3)
    assert cols.stop - cols.start == 26 and cols.start == 29


def test_bands_far_to_near():
    obstacle = torch.zeros(1, 1, H, W)
    obstacle[..., 56:, :] = 1.0  # the nearest band of the lower half (rows 56..63)
    fractions = band_obstacle_fractions(obstacle, 4, 0.6, region_start=0.5)
    assert fractions.shape == (1, 1, 4)
    assert fractions[0, 0].tolist() == [0.0, 0.0, 0.0, 1.0]


def test_far_band_needs_persistence_near_band_does_not():
    thresholds = torch.tensor([0.6, 0.45, 0.3, 0.2])
    fractions = torch.zeros(3, T, 4)
    fractions[0, -1, 0] = 1.0  # far band, one frame only
    fractions[1, -2:, 0] = 1.0  # far band, two frames
    fractions[2, -1, 3] = 0.25  # near band, current frame, above its 0.2 threshold
    detected = multi_band_obstacle_detected(fractions, thresholds, far_bands=2, min_persistent_frames=2)
    assert detected.tolist() == [False, True, True]
    fractions[2, -1, 3] = 0.15
    assert not multi_band_obstacle_detected(fractions[2:], thresholds).item()


def left_obstacle_masks(columns=slice(2, 28), rows=slice(40, 64)):
    # left of the central 30 % (columns 29..54) but reaching into the central 60 % (17..67)
    masks = free_frames()
    masks[:, :, rows, columns] = 0.0
    return masks


def test_obstacle_on_left_gives_offset_to_the_right_with_formula_magnitude():
    masks = left_obstacle_masks()
    analysis = analyze_obstacles(masks, PARAMS)
    assert analysis.detected.item()
    assert not analysis.central_override.item()
    d_free = free_space_difference(masks[:, -1], 3.0, 0.5).item()
    assert d_free > PARAMS.dead_zone  # right is freer
    speed = torch.tensor([0.8])  # m/s -> s_speed = clamp(1.6, 0.5, 1.5) = 1.5
    offset, required = avoidance_offset(analysis, speed, PARAMS)
    expected = -0.5 * 1.5 * min(max(d_free / 0.3, 0.3), 1.0)
    assert required.item()
    assert offset.item() == pytest.approx(expected, rel=1e-5)
    assert offset.item() < 0  # -y is the robot's right

    mirrored = analyze_obstacles(masks.flip(-1), PARAMS)
    mirrored_offset, _ = avoidance_offset(mirrored, speed, PARAMS)
    assert mirrored_offset.item() == pytest.approx(-expected, rel=1e-5)


def test_speed_scale_is_clamped():
    analysis = analyze_obstacles(left_obstacle_masks(), PARAMS)
    slow, _ = avoidance_offset(analysis, torch.tensor([0.05]), PARAMS)  # s = clamp(0.1) = 0.5
    mid, _ = avoidance_offset(analysis, torch.tensor([0.5]), PARAMS)  # s = 1.0
    assert slow.item() == pytest.approx(0.5 * mid.item(), rel=1e-5)


def test_dead_zone_suppresses_avoidance_for_symmetric_obstacles():
    masks = free_frames()
    masks[:, :, 40:64, 20:28] = 0.0
    masks[:, :, 40:64, 57:65] = 0.0  # mirror image: d_free == 0 exactly
    analysis = analyze_obstacles(masks, PARAMS)
    assert analysis.detected.item() and not analysis.central_override.item()
    assert abs(analysis.free_difference.item()) < PARAMS.dead_zone
    offset, required = avoidance_offset(analysis, torch.tensor([0.5]), PARAMS)
    assert not required.item() and offset.item() == 0.0


def test_no_obstacle_no_avoidance():
    analysis = analyze_obstacles(free_frames(), PARAMS)
    assert not analysis.detected.item()
    assert analysis.rho.item() == 0.0
    offset, required = avoidance_offset(analysis, torch.tensor([0.5]), PARAMS)
    assert not required.item() and offset.item() == 0.0


def test_central_override_acts_on_a_dead_centre_obstacle():
    masks = free_frames()
    masks[:, :, 44:64, 30:55] = 0.0  # symmetric about column 42, so d_free = 0: no avoidance without override
    analysis = analyze_obstacles(masks, PARAMS)
    assert analysis.central_override.item()
    assert analysis.free_difference.abs().item() < 1e-6
    offset, required = avoidance_offset(analysis, torch.tensor([0.5]), PARAMS)
    confidence = min(max(analysis.central_fraction.item() / 0.3, 0.3), 1.0)
    assert required.item()
    assert offset.item() == pytest.approx(+0.5 * 1.0 * confidence, rel=1e-5)  # tie goes left


def test_safe_target_adds_the_offset_per_step_and_recomputes_heading():
    gt = straight_actions(2)
    gt[1, :, 1] = torch.tensor([0.2, 0.4, 0.6, 0.7, 0.75])  # lateral steps 0.2, 0.2, 0.2, 0.1, 0.05
    offset = torch.tensor([-0.3, 0.5])
    target = safe_target_actions(gt, offset, torch.tensor([True, True]), 0.8)
    # straight: every step moves 0.3 right, positions by cumulative sum
    assert target[0, :, 1].tolist() == pytest.approx([-0.3, -0.6, -0.9, -1.2, -1.5], abs=1e-6)
    # steps 0.2 + 0.5 = 0.7 (within 0.8), then 0.1 + 0.5, 0.05 + 0.5
    assert target[1, :, 1].tolist() == pytest.approx([0.7, 1.4, 2.1, 2.7, 3.25], abs=1e-6)
    assert torch.allclose(target[..., 0], gt[..., 0])
    # each heading points along its step: every step of sample 0 is (1, -0.3)
    expected = [1 / math.hypot(1, 0.3), -0.3 / math.hypot(1, 0.3)]
    for h in range(5):
        assert target[0, h, 2:].tolist() == pytest.approx(expected, rel=1e-5)
    assert torch.allclose(target[..., 2:].norm(dim=-1), torch.ones(2, 5))


TURNS = {
    "straight": [0.0, 0.0, 0.0, 0.0, 0.0],
    "left": [0.3, 0.8, 1.5, 2.3, 3.2],  # the turning sample: lateral steps 0.3, 0.5, 0.7, 0.8, 0.9
    "right": [-0.3, -0.8, -1.5, -2.3, -3.2],
}


@pytest.mark.parametrize("turn", sorted(TURNS))
@pytest.mark.parametrize("offset", [0.5, -0.5])
def test_safe_target_never_moves_a_waypoint_against_the_avoidance_direction(turn, offset):
    gt = straight_actions(1)
    gt[0, :, 1] = torch.tensor(TURNS[turn])
    target = safe_target_actions(gt, torch.tensor([offset]), torch.tensor([True]), 0.8)
    shift = (target[0, :, 1] - gt[0, :, 1]) * math.copysign(1.0, offset)
    assert torch.all(shift >= -1e-6), shift
    assert torch.all(shift[1:] >= shift[:-1] - 1e-6)  # the shift only grows along the horizon
    # by hand: a step receives min(|offset|, room to the 0.8 bound in the avoidance direction)
    steps = [b - a for a, b in zip([0.0] + TURNS[turn][:-1], TURNS[turn])]
    sign = math.copysign(1.0, offset)
    applied = [min(abs(offset), max(0.0, 0.8 - sign * step)) for step in steps]
    expected = [sum(applied[: h + 1]) for h in range(5)]
    assert shift.tolist() == pytest.approx(expected, abs=1e-6)


def test_left_turn_avoiding_left_keeps_every_waypoint_left_of_the_ground_truth():
    # The first version clamped cumulative positions to +-0.8 and put waypoints 3-5 at 0.8,
    # 0.7-2.4 units to the right of this left turn although the avoidance said "go left".
    gt = straight_actions(1)
    gt[0, :, 1] = torch.tensor(TURNS["left"])
    target = safe_target_actions(gt, torch.tensor([0.5]), torch.tensor([True]), 0.8)
    assert target[0, :, 1].tolist() == pytest.approx([0.8, 1.6, 2.4, 3.2, 4.1], abs=1e-6)


def test_safe_target_is_ground_truth_without_avoidance():
    gt = straight_actions(1)
    gt[..., 2:] = torch.tensor([0.6, 0.8])  # heading not along the path: must stay untouched
    target = safe_target_actions(gt, torch.tensor([0.0]), torch.tensor([False]), 0.8)
    assert torch.equal(target, gt)


def test_safe_target_of_a_mixed_batch_shifts_only_the_sample_that_needs_it():
    # sample 0: obstacle on the left, 1 unit/step at 0.2 m and 5 Hz (v_GT 1.0 m/s, s_speed = clamp(2.0)
    # = 1.5); sample 1: free floor
    masks = torch.cat([left_obstacle_masks(), free_frames()])
    labels = straight_actions(2)
    analysis = analyze_obstacles(masks, PARAMS)
    got = safe_target(labels, analysis, PARAMS, 0.2, 5.0, 0.8)
    assert got.required.tolist() == [True, False]
    d_free = free_space_difference(masks[:1, -1], 3.0, 0.5).item()
    expected_offset = -0.5 * 1.5 * min(max(d_free / 0.3, 0.3), 1.0)
    assert got.offset[0].item() == pytest.approx(expected_offset, rel=1e-5)
    assert got.offset[1].item() == 0.0
    steps = torch.arange(1, 6, dtype=torch.float32)
    assert torch.allclose(got.actions[0, :, 1], expected_offset * steps, atol=1e-6)  # right, per step
    assert torch.equal(got.actions[1], labels[1])


def test_hinge_acts_on_each_predicted_lateral_step():
    seg = straight_actions(4)
    seg[0, :, 1] = torch.tensor([-0.2, -0.4, -0.6, -0.8, -1.0])  # offset says right (-): every step 0.2 right
    seg[1, :, 1] = torch.tensor([0.1, 0.2, 0.3, 0.4, 0.5])  # every step opposes by 0.1
    seg[2, :, 1] = torch.tensor([-0.02, -0.04, -0.06, -0.08, -0.10])  # right, each step inside the margin
    seg[3, :, 1] = torch.tensor([-0.5, -0.5, -0.5, -0.5, -0.5])  # one step right, then straight
    hinge = directional_hinge(seg, torch.tensor([-0.4, -0.4, -0.4, -0.4]), margin=0.05)
    assert hinge[0].item() == 0.0
    assert hinge[1].item() == pytest.approx(0.05 + 0.1)
    assert hinge[2].item() == pytest.approx(0.05 - 0.02)
    assert hinge[3].item() == pytest.approx(4 / 5 * 0.05)  # steps 2-5 have dy = 0: margin not met
    assert directional_hinge(seg[:1], torch.tensor([0.0])).item() == pytest.approx(0.05)  # callers mask it


def test_ground_truth_speed_in_metres_per_second():
    gt = straight_actions(1, step=1.0)  # 1 normalized unit per step
    assert ground_truth_speed(gt, metric_waypoint_spacing=0.05, fps=4).item() == pytest.approx(0.2)


def test_headings_along_path():
    positions = torch.tensor([[[1.0, 1.0], [1.0, 2.0]]])
    headings = headings_along_path(positions)
    assert headings[0, 0].tolist() == pytest.approx([math.sqrt(0.5), math.sqrt(0.5)])
    assert headings[0, 1].tolist() == pytest.approx([0.0, 1.0], abs=1e-6)


def test_batched_analysis_equals_per_sample():
    masks = (torch.rand(5, T, H, W) > 0.2).float()
    masks[:2, :, 40:, 5:30] = 0.0
    batched = analyze_obstacles(masks, PARAMS)
    for i in range(5):
        single = analyze_obstacles(masks[i : i + 1], PARAMS)
        assert single.rho.item() == pytest.approx(batched.rho[i].item(), abs=1e-6)
        assert single.detected.item() == batched.detected[i].item()
        assert single.free_difference.item() == pytest.approx(batched.free_difference[i].item(), abs=1e-6)


def test_the_config_is_the_only_source_of_the_constants():
    import dataclasses

    fields = dataclasses.fields(SafeTargetParams)
    assert all(f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING for f in fields)
    config = SaferNavConfig(safe_beta=0.7, safe_band_thresholds=[0.5, 0.4, 0.3, 0.1], floor_region_start=0.25)
    params = SafeTargetParams.from_config(config)
    assert (params.beta, params.band_thresholds, params.region_start) == (0.7, (0.5, 0.4, 0.3, 0.1), 0.25)
    assert (
        PARAMS.beta == 0.5 and PARAMS.dead_zone == 0.05 and PARAMS.lateral_clamp == 0.8
    )  # the paper's (§4.4)
