"""SAFER-Nav's loss terms and blend weight, computed by hand on three hand-made masks (paper §4.4, §4.6).

The masks (6 equal frames each, 64 x 85, floor region = the lower 32 rows):

* A: all floor: rho = 0, nothing detected, no avoidance;
* B: a near-field obstacle at the far left edge (rows 48-63, columns 0-9), outside the central 60 %
  the bands look at: rho > 0 but no detection, so gamma = eta * rho;
* C: a near-field obstacle on the left (rows 40-63, columns 2-27) reaching into the central 60 %:
  detected, right side freer, avoidance to the right.

Every expected number below is computed here from the paper's formulas with plain Python loops, not
with the functions under test.
"""

import math

import pytest
import torch
from conftest import make_safernav_config

from lerobot_safernav.policies.goal_sampling import GoalSample
from lerobot_safernav.policies.safernav.modeling_safernav import (
    SaferNavOutput,
    SaferNavPolicy,
    safernav_loss_terms,
)
from lerobot_safernav.safety.safe_target import SafeTargetParams

H, W, T, R = 64, 85, 6, 32  # R: rows of the floor region (floor_region_start 0.5)
SPACING, FPS = 0.255, 4.0


def weights():
    return [math.exp(3.0 * y / R) for y in range(R)]


def weighted_share(first_region_row: int) -> float:
    """Share of the perspective weight in region rows first_region_row..R-1."""
    w = weights()
    return sum(w[first_region_row:]) / sum(w)


def hand_masks() -> torch.Tensor:
    masks = torch.ones(3, T, 1, H, W)
    masks[1, :, :, 48:, 0:10] = 0.0
    masks[2, :, :, 40:, 2:28] = 0.0
    return masks


RHO = [0.0, 10 / W * weighted_share(16), 26 / W * weighted_share(8)]
D_FREE_C = 26 / 42 * weighted_share(8)  # right half free; the left half (42 columns) loses 26 in rows 8..31
S_SPEED = 1.5  # v_GT = 1 unit/step * 0.255 m * 4 Hz = 1.02 m/s -> clamp(2.04, 0.5, 1.5)
OFFSET_C = -0.5 * S_SPEED * min(max(D_FREE_C / 0.3, 0.3), 1.0)


def straight_labels(batch=3) -> torch.Tensor:
    x = torch.arange(1, 6, dtype=torch.float32)
    return torch.stack([x, torch.zeros(5), torch.ones(5), torch.zeros(5)], dim=-1).expand(batch, 5, 4).clone()


def goals(valid=(True, True, True), action_mask=(True, True, True)) -> GoalSample:
    n = len(valid)
    return GoalSample(
        source_sample=torch.arange(n),
        source_frame=torch.full((n,), 6),
        distance=torch.tensor([3.0, 5.0, 4.0]),
        is_negative=torch.zeros(n, dtype=torch.bool),
        valid=torch.tensor(valid),
        action_mask=torch.tensor(action_mask),
    )


def stub_output(labels) -> SaferNavOutput:
    action = labels + torch.tensor([0.1, 0.2, 0.3]).reshape(3, 1, 1)  # errors 0.01, 0.04, 0.09 per entry
    return SaferNavOutput(
        distance=torch.tensor([[2.0], [5.0], [7.0]]),
        action=action,
        seg_action=labels.clone(),
        z=None,
        seg_tokens=None,
    )


@pytest.fixture(scope="module")
def config():
    return make_safernav_config(metric_waypoint_spacing=SPACING, fps=FPS)


@pytest.fixture(scope="module")
def terms(config):
    labels = straight_labels()
    return safernav_loss_terms(
        stub_output(labels), labels, goals(), hand_masks(), config, SafeTargetParams.from_config(config)
    )


def test_the_hand_made_masks_are_what_the_test_says():
    assert 0.05 < RHO[1] < 0.15 and 2.0 * RHO[1] < 0.3  # below gamma_max: gamma = eta * rho
    assert D_FREE_C > 0.05 and OFFSET_C < 0


def test_distance_loss_is_the_mean_squared_error(terms):
    assert terms["loss_dist"].item() == pytest.approx((1.0 + 0.0 + 9.0) / 3, rel=1e-6)


def test_action_loss_weights_each_sample_by_one_plus_two_rho(terms):
    errors = [0.01, 0.04, 0.09]
    weighted = sum((1 + 2 * rho) * e for rho, e in zip(RHO, errors)) / 3
    assert terms["loss_action"].item() == pytest.approx(
        weighted / (1.0 + 1e-2), rel=1e-5
    )  # ViNT: / (mean(mask) + 0.01)
    unweighted = sum(errors) / 3 / 1.01
    assert abs(terms["loss_action"].item() - unweighted) > 0.01  # dropping 1 + 2 rho would show


def test_safe_loss_is_against_the_safe_target_plus_half_the_gated_hinge(terms):
    # The seg branch predicts the ground truth. Only C avoids: its target moves every step by OFFSET_C.
    n = math.hypot(1.0, OFFSET_C)
    per_waypoint = [(h * OFFSET_C) ** 2 + (1 - 1 / n) ** 2 + (OFFSET_C / n) ** 2 for h in range(1, 6)]
    mse_c = sum(per_waypoint) / 20
    assert terms["loss_safe_mse"].item() == pytest.approx(mse_c / 3, rel=1e-5)  # 0 against the ground truth
    # every predicted lateral step is 0, so C's hinge is the margin 0.05; A and B need no avoidance and
    # add nothing although their hinge alone would be 0.05 too; the batch mean runs over all 3 samples
    assert terms["loss_dir"].item() == pytest.approx(0.05 / 3, rel=1e-6)
    assert terms["loss_safe"].item() == pytest.approx(mse_c / 3 + 0.5 * 0.05 / 3, rel=1e-5)
    assert terms["avoid_fraction"].item() == pytest.approx(1 / 3)


def test_total_combines_the_terms_with_the_paper_weights(terms):
    expected = 0.005 * terms["loss_dist"] + 0.5 * terms["loss_action"] + 0.3 * terms["loss_safe"]
    assert terms["loss"].item() == pytest.approx(expected.item(), rel=1e-6)


def test_invalid_samples_leave_every_term_unchanged(config):
    labels = straight_labels()
    params = SafeTargetParams.from_config(config)
    invalid = goals(valid=(True, False, True), action_mask=(True, False, True))
    before = safernav_loss_terms(stub_output(labels), labels, invalid, hand_masks(), config, params)
    changed = stub_output(labels)
    changed.distance[1] = 100.0
    changed.action[1] += 5.0
    changed.seg_action[1, :, 1] = 7.0
    masks = hand_masks()
    masks[1] = 0.0
    after = safernav_loss_terms(changed, labels, invalid, masks, config, params)
    for key in ("loss_dist", "loss_action", "loss_safe_mse", "loss_dir", "loss"):
        assert after[key].item() == pytest.approx(before[key].item(), rel=1e-6), key
    assert before["loss_dist"].item() == pytest.approx((1.0 + 9.0) / 2, rel=1e-6)  # over the 2 valid samples


@pytest.mark.parametrize("eta", [2.0, 1.5])
def test_gamma_is_eta_rho_below_detection_and_gamma_max_when_detected(eta):
    policy = SaferNavPolicy(make_safernav_config(blend_eta=eta)).eval()
    labels = straight_labels()
    for sample, expected in ((0, 0.0), (1, eta * RHO[1]), (2, 0.3)):
        policy.reset()
        out = stub_output(labels)
        one = SaferNavOutput(
            out.distance[sample : sample + 1],
            out.action[sample : sample + 1],
            out.seg_action[sample : sample + 1],
            None,
            None,
        )
        policy.blend(one, hand_masks()[sample : sample + 1])
        assert policy.last_gamma.item() == pytest.approx(expected, rel=1e-5, abs=1e-7), sample
