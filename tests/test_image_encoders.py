"""The lighter image encoder option (``image_encoder="mobilenet-v3-small"``) builds every policy type on
torchvision's MobileNetV3-Small with the shapes the heads expect, saves and reloads, and refuses an
unknown name."""

import pytest
import torch
from lerobot.policies.factory import get_policy_class
from torch import nn
from torchvision.models import mobilenet_v3_small

from lerobot_safernav import schema
from lerobot_safernav.networks.image_encoders import MobileNetV3SmallEncoder

H, W = schema.DEFAULT_IMAGE_SIZE


def make(kind: str, **overrides):
    size = (96, 96) if kind == "nomad" else (H, W)
    inputs, outputs = schema.policy_features(*size, with_mask=kind == "safernav")
    policy_cls = get_policy_class(kind)
    extra = {"allow_random_backbone": True} if kind == "safernav" else {}
    torch.manual_seed(0)
    return policy_cls(
        policy_cls.config_class(
            device="cpu", input_features=inputs, output_features=outputs, **extra, **overrides
        )
    )


def count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_mobilenet_encoders_are_torchvisions_with_a_six_channel_goal_stem():
    policy = make("vint", image_encoder="mobilenet-v3-small")
    backbone = policy.model.backbone
    reference = count(mobilenet_v3_small(weights=None).features)
    assert isinstance(backbone.obs_encoder, MobileNetV3SmallEncoder)
    assert count(backbone.obs_encoder) == reference
    assert count(backbone.goal_encoder) == reference + 16 * 3 * 3 * 3  # 3 more input channels
    assert backbone.compress_obs_enc.in_features == 576
    frames = torch.randn(4, 3, H, W)
    assert backbone.encode_frames(frames).shape == (4, 512)
    assert backbone.encode_goals(frames, frames).shape == (4, 512)


def test_safernav_on_mobilenet_keeps_24_tokens_and_copies_the_observation_encoder():
    policy = make("safernav", image_encoder="mobilenet-v3-small").eval()
    model = policy.model
    assert model.seg_branch.encoder.features[0][0].in_channels == 3  # the adapter's 3 channels
    copied = model.seg_branch.encoder.state_dict()
    assert all(torch.equal(v, model.backbone.obs_encoder.state_dict()[k]) for k, v in copied.items())
    masks = (torch.rand(2, 6, 1, H, W) > 0.5).float()
    assert model.seg_branch(masks).shape == (2, 24, 512)  # a 2x3 map pooled to the paper's 2x2 grid


def test_nomad_on_mobilenet_has_group_norms_only():
    policy = make("nomad", image_encoder="mobilenet-v3-small")
    encoder = policy.model.vision_encoder.obs_encoder
    norms = [m for m in encoder.modules() if isinstance(m, nn.GroupNorm)]
    assert norms and not any(isinstance(m, nn.BatchNorm2d) for m in encoder.modules())
    assert all(m.num_channels % m.num_groups == 0 for m in norms)
    assert {m.num_channels // m.num_groups for m in norms if m.num_channels >= 16} <= set(range(16, 33))


def test_a_mobilenet_policy_saves_and_reloads_to_the_same_outputs(tmp_path):
    policy = make("vint", image_encoder="mobilenet-v3-small").eval()
    policy.save_pretrained(tmp_path)
    reloaded = get_policy_class("vint").from_pretrained(tmp_path).eval()
    assert reloaded.config.image_encoder == "mobilenet-v3-small"
    context, goal = torch.randn(2, 6, 3, H, W), torch.randn(2, 3, H, W)
    with torch.no_grad():
        assert torch.equal(policy.model(context, goal).action, reloaded.model(context, goal).action)


def test_an_unknown_encoder_is_refused_by_name():
    with pytest.raises(ValueError, match="image_encoder must be one of .*'resnet-18'"):
        make("vint", image_encoder="resnet-18")


def test_safernav_starts_from_a_mobilenet_vint_reads_its_encoder_and_refuses_another_given(tmp_path):
    vint = make("vint", image_encoder="mobilenet-v3-small")
    vint.save_pretrained(tmp_path)
    safernav = make("safernav", image_encoder="mobilenet-v3-small", vint_checkpoint=str(tmp_path))
    for name, tensor in vint.model.backbone.state_dict().items():
        assert torch.equal(safernav.model.backbone.state_dict()[name], tensor), name
    assert make("safernav", vint_checkpoint=str(tmp_path)).config.image_encoder == "mobilenet-v3-small"
    with pytest.raises(
        ValueError,
        match="records image_encoder=mobilenet-v3-small but --policy.image_encoder=efficientnet-b0 was "
        "given; leave --policy.image_encoder out to take the checkpoint's",
    ):
        make("safernav", image_encoder="efficientnet-b0", vint_checkpoint=str(tmp_path))


def test_conv4_keeps_the_4x6_map_of_a_64x85_frame_and_flattens_it():
    policy = make("vint", image_encoder="conv4")
    encoder = policy.model.backbone.obs_encoder
    frames = torch.randn(3, 3, H, W)
    assert encoder.extract_features(frames).shape == (3, 128, 4, 6)
    assert (
        encoder._fc.in_features == 128 * 4 * 6 and policy.model.backbone.compress_obs_enc.in_features == 256
    )
    assert policy.model.backbone.goal_encoder.features[0].in_channels == 6
    # Flattened, not averaged: moving the map's content changes the feature an average pool would keep.
    encoder.eval()
    with torch.no_grad():
        feature_map = encoder.extract_features(frames)
        flat = torch.relu(encoder._fc(feature_map.flatten(1)))
        rolled = torch.relu(encoder._fc(feature_map.roll(2, dims=-1).flatten(1)))
        assert torch.allclose(encoder.pooled_features(frames), flat)
        assert torch.allclose(feature_map.mean((2, 3)), feature_map.roll(2, dims=-1).mean((2, 3)))
        assert not torch.allclose(flat, rolled)


def test_safernav_and_nomad_build_on_conv4_with_their_token_shapes():
    safernav = make("safernav", image_encoder="conv4").eval()
    masks = (torch.rand(2, 6, 1, H, W) > 0.5).float()
    assert safernav.model.seg_branch.projection.in_features == 128
    assert safernav.model.seg_branch(masks).shape == (2, 24, 512)  # the 4x6 map pooled to the 2x2 grid
    nomad = make("nomad", image_encoder="conv4")
    encoder = nomad.model.vision_encoder.obs_encoder
    assert encoder.extract_features(torch.randn(2, 3, 96, 96)).shape == (2, 128, 6, 6)
    assert encoder.pooled_features(torch.randn(2, 3, 96, 96)).shape == (2, 256)  # resized to 4x6 first


def test_seg_cell_batch_norm_standardizes_each_cells_channels_before_the_projection():
    """``seg_cell_batch_norm``: in training each (grid cell, channel) of the encoder's 2x2 map enters the
    projection standardized over the batch's frames (zero mean, unit variance up to BatchNorm's eps); in
    eval the running statistics replace the batch's, so a frame's tokens do not depend on other frames."""
    policy = make("safernav", image_encoder="conv4", seg_cell_batch_norm=True, batch_norm_momentum=0.5)
    branch = policy.model.seg_branch
    masks = (torch.rand(8, 1, H, W) > 0.5).float()
    seen = {}
    branch.projection.register_forward_hook(lambda module, args, out: seen.update(cells=args[0]))
    branch.train()
    branch.encode_frames(masks)
    cells = seen["cells"].reshape(8, -1)
    assert seen["cells"].shape == (8, 4, 128)
    assert torch.allclose(cells.mean(0), torch.zeros(4 * 128), atol=1e-5)
    # the reference: the pooled map standardized per cell and channel by hand (BatchNorm's eps kept)
    from lerobot_safernav.policies.safernav.modeling_safernav import one_hot_masks

    with torch.no_grad():
        grid = torch.nn.functional.adaptive_avg_pool2d(
            branch.encoder.extract_features(branch.adapter(one_hot_masks(masks))), 2
        )
        flat = grid.flatten(2).transpose(1, 2).reshape(8, -1)
        reference = (flat - flat.mean(0)) / torch.sqrt(flat.var(0, unbiased=False) + branch.cell_norm.eps)
    assert torch.allclose(cells, reference, atol=1e-4)
    variance = flat.var(0, unbiased=False)
    assert torch.allclose(
        cells.var(0, unbiased=False), variance / (variance + branch.cell_norm.eps), atol=1e-3
    )
    assert branch.cell_norm.momentum == 0.5  # the config's batch_norm_momentum, as the encoder's
    branch.eval()
    with torch.no_grad():
        together = branch.encode_frames(masks)
        alone = branch.encode_frames(masks[:1])
    assert torch.allclose(together[:1], alone, atol=1e-5)
    off = make("safernav", image_encoder="conv4")
    assert off.model.seg_branch.cell_norm is None
    assert not any("cell_norm" in key for key in off.state_dict())  # the paper's branch: no extra keys


def test_the_light_name_list_is_the_encoder_registry_and_configs_do_not_import_the_networks():
    import subprocess
    import sys

    from lerobot_safernav.networks.encoder_names import IMAGE_ENCODERS
    from lerobot_safernav.networks.image_encoders import ENCODER_CLASSES

    assert tuple(ENCODER_CLASSES) == IMAGE_ENCODERS
    probe = (
        "import sys; import lerobot_safernav.policies.configuration_navigation; "
        "print('lerobot_safernav.networks.image_encoders' in sys.modules)"
    )
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split() == ["False"]  # nor, through it, torchvision
