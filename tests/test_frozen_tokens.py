"""Cached observation tokens of the frozen backbone: same losses as the full forward, never stale."""

import pytest
import torch
from conftest import make_safernav_config

from lerobot_safernav.policies.safernav.frozen_tokens import window_frame_indices
from lerobot_safernav.policies.safernav.modeling_safernav import SaferNavPolicy

H, W, WINDOW = 64, 85, 26


def windowed_batch(indices, seed=0, pad_first=0):
    """Samples whose windows are slices of one synthetic episode of 60 frames: sample i is centred
    on frame ``indices[i]``, so windows overlap exactly as LeRobot's do."""
    g = torch.Generator().manual_seed(seed)
    episode = torch.randn(60, 3, H, W, generator=g)
    masks = torch.ones(60, 1, H, W)
    masks[:, :, 44:, 10:35] = 0.0
    rgb, mask, pad = [], [], []
    for index in indices:
        slots = torch.arange(index - 5, index + 21)
        pad.append((slots < 0) | (slots >= 60))
        slots = slots.clamp(0, 59)
        rgb.append(episode[slots])
        mask.append(masks[slots])
    return {
        "observation.image": torch.stack(rgb),
        "observation.mask": torch.stack(mask),
        "observation.image_is_pad": torch.stack(pad),
        "action": torch.randn(len(indices), 1, 20, generator=g) * 0.05,
        "episode_index": torch.zeros(len(indices), dtype=torch.int64),
        "index": torch.tensor(indices),
    }


def test_context_indices_repeat_the_first_frame_where_padded():
    pad = torch.tensor([[True, True, False, False, False, False], [False] * 6])
    indices = window_frame_indices(torch.tensor([3, 40]), pad, 5)
    assert indices.tolist() == [[0, 0, 0, 1, 2, 3], [35, 36, 37, 38, 39, 40]]


@pytest.fixture(scope="module")
def policies():
    torch.manual_seed(0)
    cached = SaferNavPolicy(make_safernav_config()).eval()
    plain = SaferNavPolicy(make_safernav_config(cache_frozen_tokens=False)).eval()
    plain.load_state_dict(cached.state_dict())
    return cached, plain


def losses(policy, batch):
    torch.manual_seed(1)  # the hand-built batch's goal draws and dropout come from the global RNG
    return policy.forward(batch)[1]


def test_cached_tokens_give_the_full_forwards_losses_and_are_reused(policies):
    cached, plain = policies
    cached.frame_tokens.clear()
    first = windowed_batch([2, 10, 11, 30])  # overlapping contexts; sample 0 is padded at the start
    reference = losses(plain, first)
    got = losses(cached, first)
    for key in ("loss_dist", "loss_action", "loss_safe", "loss"):
        assert got[key] == pytest.approx(reference[key], rel=1e-5, abs=1e-6), key
    # 24 context slots, 17 distinct frames (0-2 padded or shared, 5-11 shared by two samples)
    assert len(cached.frame_tokens) == len(
        set(
            window_frame_indices(first["index"], first["observation.image_is_pad"][:, :6], 5)
            .flatten()
            .tolist()
        )
    )
    misses = cached.frame_tokens.misses
    second = windowed_batch([11, 12, 30, 31])  # mostly frames seen before
    reference, got = losses(plain, second), losses(cached, second)
    assert got["loss"] == pytest.approx(reference["loss"], rel=1e-5, abs=1e-6)
    assert cached.frame_tokens.misses - misses == 2  # frames 12 and 31 only
    assert got["token_hit_rate"] == pytest.approx(22 / 48)  # cumulative: 0 of 24 slots, then 22 of 24


def test_a_changed_frame_at_a_cached_index_is_encoded_again(policies):
    cached, plain = policies
    cached.frame_tokens.clear()
    losses(cached, windowed_batch([20, 40], seed=0))
    other_dataset = windowed_batch([20, 40], seed=7)  # same indices, other pixels
    misses = cached.frame_tokens.misses
    got, reference = losses(cached, other_dataset), losses(plain, other_dataset)
    assert cached.frame_tokens.misses - misses == 12
    assert got["loss"] == pytest.approx(reference["loss"], rel=1e-5, abs=1e-6)


def test_changed_backbone_weights_clear_the_cache():
    torch.manual_seed(0)
    policy = SaferNavPolicy(make_safernav_config()).eval()
    losses(policy, windowed_batch([20]))
    assert len(policy.frame_tokens) == 6
    with torch.no_grad():
        policy.model.backbone.compress_obs_enc.bias.add_(1.0)  # e.g. load_state_dict of other weights
    misses = policy.frame_tokens.misses
    losses(policy, windowed_batch([20]))
    assert policy.frame_tokens.misses - misses == 6  # nothing reused


def test_no_cache_without_a_frozen_backbone():
    policy = SaferNavPolicy(make_safernav_config(freeze_backbone=False))
    assert policy.frame_tokens is None
