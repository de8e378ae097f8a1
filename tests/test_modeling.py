"""SAFER-Nav network: sizes, shapes, freezing, initialization, inference history and blending."""

import copy

import pytest
import torch
from conftest import make_safernav_config

from lerobot_safernav.policies.safernav.modeling_safernav import SaferNavPolicy
from lerobot_safernav.safety.blending import (
    blend_actions,
    hysteresis_blend_weight,
    instantaneous_blend_weight,
)
from lerobot_safernav.safety.safe_target import SafeTargetParams, analyze_obstacles

B, H, W = 2, 64, 85
EFFICIENTNET_B0_PARAMS = 4_007_548  # efficientnet-b0 without its classifier, 3 input channels


def count(module):
    return sum(p.numel() for p in module.parameters())


def linear(i, o):
    return i * o + o


def transformer_layer(d, ff):
    return linear(d, 3 * d) + linear(d, d) + linear(d, ff) + linear(ff, d) + 4 * d


def mha(d):
    return linear(d, 3 * d) + linear(d, d)


def training_batch(batch=B, window=26, seed=0):
    g = torch.Generator().manual_seed(seed)
    masks = torch.ones(batch, window, 1, H, W)
    masks[:, :, :, 40:, 5:30] = 0.0
    return {
        "observation.image": torch.randn(batch, window, 3, H, W, generator=g),
        "observation.mask": masks,
        "observation.image_is_pad": torch.zeros(batch, window, dtype=torch.bool),
        "action": torch.randn(batch, 1, 20, generator=g) * 0.05,
        "episode_index": torch.arange(batch),
    }


def test_parameter_counts_per_module(safernav_policy):
    model = safernav_policy.model
    d = 512
    assert count(model.backbone.obs_encoder) == EFFICIENTNET_B0_PARAMS
    assert count(model.backbone.goal_encoder) == EFFICIENTNET_B0_PARAMS + 32 * 3 * 3 * 3  # 6-channel stem
    mlp_to_z = linear(7 * d, d) + linear(d, 256) + linear(256, 128) + linear(128, 64) + linear(64, 32)
    assert count(model.backbone.decoder) == 4 * transformer_layer(d, 4 * d) + mlp_to_z
    assert count(model.backbone.compress_obs_enc) == linear(1280, d)
    seg = (
        linear(2, 3)
        + EFFICIENTNET_B0_PARAMS
        + linear(1280, d)
        + 4 * d
        + 2 * transformer_layer(d, 4 * d)
        + 2 * d
    )
    assert count(model.seg_branch) == seg
    assert count(model.bridge) == linear(32, d) + mha(d) + linear(d, 32) + 2 * 32
    seg_mlp = linear(d, 256) + 2 * 256 + linear(256, 128) + 2 * 128 + linear(128, 20)
    assert count(model.seg_action_branch) == d + mha(d) + seg_mlp
    assert count(model.dist_head) == linear(32, 1)
    assert count(model.action_head) == linear(32, 64) + 2 * 64 + linear(64, 128) + 2 * 128 + linear(128, 20)
    trainable = sum(p.numel() for p in safernav_policy.get_optim_params())
    assert trainable == count(model) - count(model.backbone)
    assert all(not p.requires_grad for p in model.backbone.parameters())


def test_output_shapes(safernav_policy):
    model = safernav_policy.model.eval()
    with torch.no_grad():
        out = model(torch.randn(B, 6, 3, H, W), torch.randn(B, 3, H, W), torch.ones(B, 6, 1, H, W))
    assert out.seg_tokens.shape == (B, 24, 512)
    assert out.z.shape == (B, 32)
    assert out.distance.shape == (B, 1)
    assert out.action.shape == (B, 5, 4) and out.seg_action.shape == (B, 5, 4)
    assert torch.allclose(out.action[..., 2:].norm(dim=-1), torch.ones(B, 5), atol=1e-5)
    frame_tokens = model.seg_branch.encode_frames(torch.ones(3, 1, H, W))
    assert frame_tokens.shape == (3, 4, 512)


def test_heads_share_a_contexts_tokens_across_its_consecutive_latents(safernav_policy):
    """(C, 24, d) tokens serving k consecutive rows of z each: the same outputs as one copy of the
    tokens per row (what training and deployment did before sharing), to float tolerance."""
    model = safernav_policy.model.eval()
    contexts, per_context = 3, 4
    g = torch.Generator().manual_seed(5)
    tokens = torch.randn(contexts, 24, 512, generator=g)
    z = torch.randn(contexts * per_context, 32, generator=g)
    with torch.no_grad():
        shared = model.heads(z, tokens)
        copied = model.heads(z, tokens.repeat_interleave(per_context, dim=0))
    assert shared.seg_action.shape == copied.seg_action.shape == (contexts * per_context, 5, 4)
    for name in ("distance", "action", "seg_action", "z"):
        # 1e-5: with one thread the batch-3 and batch-12 attention kernels differ by ~2e-6
        assert torch.allclose(getattr(shared, name), getattr(copied, name), atol=1e-5), name
    # the rows of one context share its seg-only action; other contexts differ
    assert torch.equal(shared.seg_action[0], shared.seg_action[per_context - 1])
    assert not torch.allclose(shared.seg_action[0], shared.seg_action[per_context])
    with pytest.raises(ValueError, match="10 latents cannot share 3 token sequences"):
        model.heads(z[:10], tokens)


def test_segmentation_encoder_starts_equal_to_observation_encoder():
    torch.manual_seed(1)
    model = SaferNavPolicy(make_safernav_config()).model
    obs, seg = model.backbone.obs_encoder.state_dict(), model.seg_branch.encoder.state_dict()
    assert obs.keys() == seg.keys()
    assert all(torch.equal(obs[k], seg[k]) for k in obs)
    assert (
        model.seg_branch.encoder._conv_stem.weight.data_ptr()
        != model.backbone.obs_encoder._conv_stem.weight.data_ptr()
    )


def test_frozen_backbone_gets_no_gradient_and_keeps_batchnorm_statistics():
    torch.manual_seed(2)
    policy = SaferNavPolicy(make_safernav_config())
    policy.train()
    assert not policy.model.backbone.training and policy.model.seg_branch.training
    backbone_before = copy.deepcopy(policy.model.backbone.state_dict())
    seg_before = copy.deepcopy(policy.model.seg_branch.encoder.state_dict())
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)
    loss, info = policy.forward(training_batch())
    loss.backward()
    optimizer.step()
    assert all(p.grad is None for p in policy.model.backbone.parameters())
    after = policy.model.backbone.state_dict()
    changed = [k for k in backbone_before if not torch.equal(backbone_before[k], after[k])]
    assert changed == []  # weights and BatchNorm running statistics
    seg_after = policy.model.seg_branch.encoder.state_dict()
    assert not torch.equal(
        seg_before["_bn0.running_mean"], seg_after["_bn0.running_mean"]
    )  # trainable: updates
    assert policy.model.seg_branch.adapter.weight.grad is not None
    assert set(info) >= {"loss_dist", "loss_action", "loss_safe", "loss_dir", "loss"}
    expected = 0.005 * info["loss_dist"] + 0.5 * info["loss_action"] + 0.3 * info["loss_safe"]
    assert info["loss"] == pytest.approx(expected, rel=1e-5)


def test_frozen_seg_encoder_keeps_its_weights_and_follows_the_batches_statistics():
    """``freeze_seg_encoder``: the adapter and encoder get no gradient and are left out of the optimizer
    while their BatchNorm statistics update; the rest of the branch and the heads still train."""
    torch.manual_seed(2)
    policy = SaferNavPolicy(make_safernav_config(freeze_seg_encoder=True, seg_cell_batch_norm=True))
    policy.train()
    branch = policy.model.seg_branch
    frozen = {id(p) for p in [*branch.adapter.parameters(), *branch.encoder.parameters()]}
    optimized = policy.get_optim_params()
    assert not frozen & {id(p) for p in optimized}
    before = copy.deepcopy(branch.state_dict())
    optimizer = torch.optim.AdamW(optimized, lr=1e-3)
    loss, _ = policy.forward(training_batch())
    loss.backward()
    optimizer.step()
    after = branch.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    weights = {k for k in before if k.startswith(("adapter.", "encoder.")) and "running_" not in k}
    assert weights and not changed & {k for k in weights if not k.endswith("num_batches_tracked")}
    assert {"encoder._bn0.running_mean", "cell_norm.running_mean", "projection.weight"} <= changed
    assert all(p.grad is None for p in branch.encoder.parameters())


def test_invalid_samples_do_not_contribute():
    torch.manual_seed(3)
    policy = SaferNavPolicy(make_safernav_config()).eval()
    batch = training_batch(batch=3)
    batch["episode_index"] = torch.tensor([0, 0, 1])
    batch["observation.image_is_pad"][1, :3] = True  # sample 1 lacks a full context
    torch.manual_seed(0)
    _, info = policy.forward(batch)
    assert info["valid_fraction"] == pytest.approx(2 / 3)
    # Whatever the invalid sample's masks and labels, no term changes (plain means would change).
    # Its RGB frames stay: they may serve as another sample's negative goal.
    batch["observation.mask"][1] = 0.0
    batch["action"][1] += 3.0
    torch.manual_seed(0)
    _, changed = policy.forward(batch)
    for key in ("loss_dist", "loss_action", "loss_safe", "loss"):
        assert changed[key] == pytest.approx(info[key], rel=1e-6), key


def obstacle_mask(present: bool):
    mask = torch.ones(1, 1, H, W)
    if present:
        mask[..., 52:, 10:40] = 0.0  # near field, left
    return mask


def test_gamma_sequence_follows_formula_over_obstacle_appearance_and_disappearance(safernav_policy):
    policy = safernav_policy.eval()
    policy.reset()
    script = [False] * 3 + [True] * 3 + [False] * 5
    params = SafeTargetParams.from_config(policy.config)
    history, expected, gamma_prev = [], [], None
    goal = torch.randn(1, 3, H, W)
    for present in script:
        mask = obstacle_mask(present)
        history = (history or [mask] * 6)[-5:] + [mask] if history else [mask] * 6
        analysis = analyze_obstacles(torch.stack(history, 1)[:, :, 0], params)
        now = instantaneous_blend_weight(analysis.rho, analysis.detected, 2.0, 0.3)
        gamma_prev = hysteresis_blend_weight(now, gamma_prev, 0.7)
        expected.append(gamma_prev.item())
        policy.select_action(
            {
                "observation.image": torch.randn(1, 3, H, W),
                "observation.mask": mask,
                "observation.goal_image": goal,
            }
        )
        assert policy.last_gamma.item() == pytest.approx(expected[-1], abs=1e-6)
    # the formula itself: gamma_max while detected, then decays by delta per step
    assert expected[3:6] == pytest.approx([0.3] * 3)
    assert expected[6:9] == pytest.approx([0.3 * 0.7, 0.3 * 0.7**2, 0.3 * 0.7**3])
    assert expected[:3] == pytest.approx([0.0] * 3)
    policy.reset()
    assert policy.last_gamma is None and len(policy.history) == 0


def test_blend_is_convex_combination_with_unit_heading():
    main = torch.tensor([[[1.0, 0.0, 1.0, 0.0]] * 5])
    seg = torch.tensor([[[1.0, 1.0, 0.0, 1.0]] * 5])
    out = blend_actions(main, seg, torch.tensor([0.3]))
    assert out[0, 0, :2].tolist() == pytest.approx([1.0, 0.3])
    assert out[0, 0, 2:].norm().item() == pytest.approx(1.0)
    assert torch.equal(blend_actions(main, seg, torch.tensor([0.0])), main)


def test_history_keeps_training_interval_when_called_faster():
    policy = SaferNavPolicy(make_safernav_config(inference_rate_hz=12.0)).eval()  # 3 calls per 4 Hz frame
    goal = torch.zeros(1, 3, H, W)
    for call in range(7):
        frame = torch.full((1, 3, H, W), float(call))
        policy.select_action(
            {
                "observation.image": frame,
                "observation.mask": torch.ones(1, 1, H, W),
                "observation.goal_image": goal,
            }
        )
    rgb, _ = policy.history.stacked()
    # the live frame (call 6) and those 3 and 6 calls before it; earlier slots hold the first frame
    assert rgb[0, :, 0, 0, 0].tolist() == [0.0, 0.0, 0.0, 0.0, 3.0, 6.0]


def test_predict_action_chunk_is_metric():
    torch.manual_seed(4)
    policy = SaferNavPolicy(make_safernav_config(metric_waypoint_spacing=0.05)).eval()
    obs = {
        "observation.image": torch.randn(1, 3, H, W),
        "observation.mask": torch.ones(1, 1, H, W),
        "observation.goal_image": torch.randn(1, 3, H, W),
    }
    chunk = policy.predict_action_chunk(obs)
    gamma = policy.last_gamma
    rgb, masks = torch.stack([obs["observation.image"]] * 6, 1), torch.stack([obs["observation.mask"]] * 6, 1)
    with torch.no_grad():
        out = policy.model(rgb, obs["observation.goal_image"], masks)
    raw = blend_actions(out.action, out.seg_action, gamma)
    assert chunk.shape == (1, 5, 4)
    assert torch.allclose(chunk[..., :2], raw[..., :2] * 0.05, atol=1e-6)
    assert torch.allclose(chunk[..., 2:], raw[..., 2:], atol=1e-6)


def test_cpu_threads_leave_busy_cores_to_others():
    from lerobot_safernav.policies.policy_common import cpu_threads_for

    assert cpu_threads_for(None, usable=2, load=0.1, environment={}) == 2
    assert cpu_threads_for(None, usable=2, load=1.2, environment={}) == 1  # another process keeps a core busy
    assert cpu_threads_for(None, usable=2, load=3.5, environment={}) == 1
    assert cpu_threads_for(3, usable=2, load=3.5, environment={}) == 3  # asked for: as asked
    assert (
        cpu_threads_for(None, usable=2, load=0.0, environment={"OMP_NUM_THREADS": "2"}) is None
    )  # the user's setting wins


def test_safernav_refuses_placeholder_or_unrecorded_masks_naming_the_flag():
    from types import SimpleNamespace

    from lerobot_safernav import schema

    def meta(mask_source):
        features = schema.dataset_features(64, 85, 0.255, mask_source)
        return SimpleNamespace(features=features, repo_id="user/data", fps=4)

    config = make_safernav_config()
    with pytest.raises(schema.SchemaError, match="placeholders.*--segmenter oneformer"):
        SaferNavPolicy(config, dataset_meta=meta(schema.mask_source_record("none")))
    with pytest.raises(
        schema.SchemaError, match="does not record what produced its masks.*allow_unrecorded_masks"
    ):
        SaferNavPolicy(config, dataset_meta=meta(None))
    recorded = meta(schema.mask_source_record("oneformer", model_id="shi-labs/oneformer_ade20k_swin_large"))
    assert SaferNavPolicy(config, dataset_meta=recorded).config is config  # real masks: accepted
    assert (
        SaferNavPolicy(make_safernav_config(allow_unrecorded_masks=True), dataset_meta=meta(None)) is not None
    )
