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


def make(**overrides):
    inputs, outputs = schema.policy_features()
    policy_cls = get_policy_class("gnm")
    torch.manual_seed(0)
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
    with pytest.raises(
        ValueError,
        match="built with image_encoder 'conv4' but this policy has 'mobilenet-v2'; "
        "pass --policy.image_encoder=conv4",
    ):
        make(gnm_checkpoint=str(tmp_path / "gnm"))
    vint_cls = get_policy_class("vint")
    inputs, outputs = schema.policy_features()
    vint = vint_cls(
        vint_cls.config_class(
            device="cpu", input_features=inputs, output_features=outputs, image_encoder="conv4"
        )
    )
    vint.save_pretrained(tmp_path / "vint")
    with pytest.raises(ValueError, match="policy type 'vint' is not a gnm checkpoint"):
        make(image_encoder="conv4", gnm_checkpoint=str(tmp_path / "vint"))
