"""The ``gnm`` policy: GNM's architecture (stacked frames, two encoders, the 256 -> 32 MLP), its pixel
"tokens" giving the same outputs as the direct forward, ViNT's loss, and the strict start from a saved
``gnm`` policy."""

import pytest
import torch
from lerobot.policies.factory import get_policy_class

from lerobot_safernav import schema
from lerobot_safernav.policies.gnm.modeling_gnm import GNMModel
from lerobot_safernav.policies.vint.modeling_vint import ViNTPolicy

H, W = schema.DEFAULT_IMAGE_SIZE


def make(kind: str = "gnm", seed: int = 0, **overrides):
    inputs, outputs = schema.policy_features()  # a type that reads no masks drops them
    policy_cls = get_policy_class(kind)
    torch.manual_seed(seed)
    return policy_cls(
        policy_cls.config_class(device="cpu", input_features=inputs, output_features=outputs, **overrides)
    )


def test_gnm_stacks_the_context_and_the_goal_on_channels_as_gnm_does():
    policy = make()
    model = policy.model
    assert isinstance(model, GNMModel) and isinstance(policy, ViNTPolicy)  # ViNT's loss and data path
    assert model.obs_encoder.features[0][0].in_channels == 3 * 6  # P + 1 = 6 frames
    assert model.goal_encoder.features[0][0].in_channels == 3 * 7  # and the goal
    assert (
        model.compress_observation[0].in_features == 1280
        and model.compress_observation[0].out_features == 1024
    )
    assert [m.out_features for m in model.linear_layers if isinstance(m, torch.nn.Linear)] == [256, 32]
    assert model.linear_layers[0].in_features == 2048
    assert model.action_predictor[0].out_features == 20 and model.dist_predictor[0].in_features == 32
    assert "mask" not in str(sorted(policy.config.input_features))  # reads no masks


def test_pixel_tokens_give_the_direct_forward_and_the_goal_changes_the_output():
    model = make(image_encoder="conv4").model.eval()
    g = torch.Generator().manual_seed(3)
    context, goal = torch.randn(2, 6, 3, H, W, generator=g), torch.randn(2, 3, H, W, generator=g)
    with torch.no_grad():
        direct = model(context, goal)
        tokens = model.encode_observations(context.flatten(0, 1)).reshape(2, 6, -1)
        via_tokens = model.heads(model.decode(tokens, model.encode_goals(context[:, -1], goal)))
        other_goal = model(context, goal.flip(0))
        # the channel stack is oldest frame first, goal last
        stacked = torch.cat([context.flatten(1, 2), goal], dim=1)
        fused = model.compress_goal(model.goal_encoder.pooled_features(stacked))
        obs = model.compress_observation(model.obs_encoder.pooled_features(context.flatten(1, 2)))
        by_hand = model.heads(model.linear_layers(torch.cat([obs, fused], dim=1)))
    assert tokens.shape == (2, 6, 3 * H * W)
    assert torch.equal(direct.action, via_tokens.action) and torch.equal(direct.distance, via_tokens.distance)
    assert torch.allclose(direct.action, by_hand.action) and torch.allclose(direct.distance, by_hand.distance)
    assert not torch.allclose(direct.distance, other_goal.distance)
    assert direct.action.shape == (2, 5, 4) and direct.z.shape == (2, 32)
    assert torch.allclose(
        direct.action[..., 2:].norm(dim=-1), torch.ones(2, 5)
    )  # headings on the unit circle


def test_gnm_starts_strictly_from_a_saved_gnm_and_refuses_other_checkpoints(tmp_path):
    trained = make(image_encoder="conv4")
    trained.save_pretrained(tmp_path / "gnm")
    started = make(image_encoder="conv4", gnm_checkpoint=str(tmp_path / "gnm"))
    for name, tensor in trained.model.state_dict().items():
        assert torch.equal(started.model.state_dict()[name], tensor), name
    assert started.config.gnm_checkpoint is None and "gnm" in started.config.initialized_from
    assert make(gnm_checkpoint=str(tmp_path / "gnm")).config.image_encoder == "conv4"  # the checkpoint's
    with pytest.raises(
        ValueError,
        match="records image_encoder=conv4 but --policy.image_encoder=mobilenet-v2 was given; "
        "leave --policy.image_encoder out to take the checkpoint's",
    ):
        make(image_encoder="mobilenet-v2", gnm_checkpoint=str(tmp_path / "gnm"))
    make("vint", image_encoder="conv4").save_pretrained(tmp_path / "vint")
    with pytest.raises(ValueError, match="policy type 'vint' is not a gnm checkpoint"):
        make(image_encoder="conv4", gnm_checkpoint=str(tmp_path / "vint"))


def test_safernav_on_the_gnm_backbone_starts_from_a_saved_gnm_and_is_the_gnm_up_to_z(tmp_path):
    gnm = make(image_encoder="conv4")
    gnm.save_pretrained(tmp_path / "gnm")
    safer = make(
        "safernav", seed=1, backbone="gnm", image_encoder="conv4", vint_checkpoint=str(tmp_path / "gnm")
    )
    backbone = safer.model.backbone
    # every backbone tensor is the gnm's, under the gnm's names; the gnm's heads are not taken
    assert set(backbone.state_dict()) == {
        k for k in gnm.model.state_dict() if not k.startswith(("dist_predictor", "action_predictor"))
    }
    for name, tensor in backbone.state_dict().items():
        assert torch.equal(tensor, gnm.model.state_dict()[name]), name
    assert safer.config.vint_checkpoint is None and "GNM backbone" in safer.config.initialized_from
    assert all(not p.requires_grad for p in backbone.parameters())  # frozen (§4.5)
    assert safer.frame_tokens is None  # nothing per frame to cache: GNM's tokens are pixels
    assert "a frozen GNM (not the paper's ViNT) backbone" in safer.method_summary  # the model card says so

    g = torch.Generator().manual_seed(4)
    context, goal = torch.randn(2, 6, 3, H, W, generator=g), torch.randn(2, 3, H, W, generator=g)
    masks = (torch.rand(2, 6, 1, H, W, generator=g) > 0.5).float()
    safer.eval(), gnm.eval()
    with torch.no_grad():
        out = safer.model(context, goal, masks)
        z_gnm = gnm.model(context, goal).z
        # the incremental path (per-frame tokens, then decode) gives the same z and outputs
        tokens = safer.model.encode_observations(context.flatten(0, 1)).reshape(2, 6, -1)
        z_tokens = safer.model.decode(tokens, safer.model.encode_goals(context[:, -1], goal))
        seg = safer.model.refine_masks(safer.model.encode_masks(masks.flatten(0, 1)).reshape(2, 6, 4, -1))
        via_tokens = safer.model.heads(z_tokens, seg)
    assert torch.equal(z_tokens, z_gnm)
    assert out.seg_tokens.shape == (2, 24, 512) and out.seg_action.shape == (2, 5, 4)
    assert torch.allclose(via_tokens.action, out.action, atol=1e-6)
    # the bridge adds the masks to z: other masks, another latent
    with torch.no_grad():
        other = safer.model(context, goal, 1.0 - masks)
    assert not torch.allclose(other.z, out.z)


def test_safernav_on_the_gnm_backbone_refuses_a_vint_source_and_a_missing_one_in_one_line(tmp_path):
    make("vint", image_encoder="conv4").save_pretrained(tmp_path / "vint")
    with pytest.raises(ValueError, match="policy type 'vint' is not a gnm checkpoint"):
        make(
            "safernav", seed=1, backbone="gnm", image_encoder="conv4", vint_checkpoint=str(tmp_path / "vint")
        )
    with pytest.raises(
        ValueError, match="freezes the GNM backbone .* --policy.vint_checkpoint=<gnm policy folder"
    ):
        make("safernav", seed=1, backbone="gnm", image_encoder="conv4")
    with pytest.raises(ValueError, match=r"backbone='resnet' is not one of \['vint', 'gnm'\]"):
        make("safernav", seed=1, backbone="resnet")


def test_train_distance_head_only_moves_the_distance_head_and_nothing_else(tmp_path):
    from test_pair_expansion import window_batch

    make(image_encoder="conv4", batch_norm_momentum=0.5).save_pretrained(tmp_path / "gnm")
    policy = make(
        image_encoder="conv4",
        batch_norm_momentum=0.5,  # a training-mode BatchNorm would move its statistics visibly
        gnm_checkpoint=str(tmp_path / "gnm"),
        train_distance_head_only=True,
        contexts_per_window=2,
    )
    before = {k: v.clone() for k, v in policy.model.state_dict().items()}
    trainable = {n for n, p in policy.named_parameters() if p.requires_grad}
    assert trainable == {"model.dist_predictor.0.weight", "model.dist_predictor.0.bias"}
    batch = {k: v.float() if v.is_floating_point() else v for k, v in window_batch(policy.config, 3).items()}
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-2)
    policy.train()
    for _ in range(2):
        loss, info = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    # the loss is the distance term alone; the action head is not trained
    assert loss.item() == pytest.approx(policy.config.alpha * 1e-2 * info["loss_dist"], rel=1e-6)
    after = policy.model.state_dict()
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    assert moved == {"dist_predictor.0.weight", "dist_predictor.0.bias"}  # BatchNorm statistics included
    assert policy.training and not policy.model.training


def test_train_distance_head_only_refuses_a_policy_with_no_weights_to_fine_tune():
    with pytest.raises(ValueError, match="none were given; pass --policy.gnm_checkpoint=<gnm policy folder"):
        make(image_encoder="conv4", train_distance_head_only=True)
    with pytest.raises(ValueError, match="pass --policy.vint_checkpoint=<vint policy folder"):
        make("vint", image_encoder="conv4", train_distance_head_only=True)


def test_random_safernav_on_the_gnm_backbone_gets_its_batch_norm_calibrated():
    """testing.random_policy on SAFER-Nav's GNM backbone (which keeps no context size of its own): every
    BatchNorm's running statistics come from one forward pass on 6-frame contexts, as on ViNT's."""
    from lerobot_safernav.testing.random_policy import random_policy

    # conv4 has no BatchNorm; MobileNetV3-Small is the smallest encoder that has
    policy = random_policy("safernav", seed=2, backbone="gnm", image_encoder="mobilenet-v3-small")
    backbone = policy.model.backbone
    norms = [m for m in policy.model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    assert any(n is m for n in norms for m in backbone.modules())  # the backbone's are among them
    assert norms and all(int(m.num_batches_tracked) == 1 for m in norms)
    assert not any(torch.equal(m.running_var, torch.ones_like(m.running_var)) for m in norms)
    assert backbone.obs_encoder.features[0][0].in_channels == 3 * 6  # P + 1 = 6 frames stacked, as calibrated
