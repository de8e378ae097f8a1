"""Our EfficientNet-B0 against efficientnet_pytorch 0.7.1 (the implementation ViNT was trained with)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from lerobot_safernav.networks.efficientnet import EfficientNetB0, drop_connect

efficientnet_pytorch = pytest.importorskip("efficientnet_pytorch")

B = 2
# efficientnet_pytorch 0.7.1 B0 without its 1000-way classifier (1280*1000 + 1000 params).
KNOWN_B0_PARAMS_WITHOUT_FC = 4_007_548


def reference_b0(in_channels: int) -> nn.Module:
    return efficientnet_pytorch.EfficientNet.from_name("efficientnet-b0", in_channels=in_channels)


def without_fc(state_dict: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v for k, v in state_dict.items() if not k.startswith("_fc.")}


def randomize_batch_norms(model: nn.Module, seed: int) -> None:
    """Non-trivial BN statistics and affine terms, so eval-mode BN is not an identity map."""
    gen = torch.Generator().manual_seed(seed)
    for module in model.modules():
        if isinstance(module, nn.BatchNorm2d):
            n = module.num_features
            module.running_mean.copy_(0.2 * torch.randn(n, generator=gen))
            module.running_var.copy_(0.5 + torch.rand(n, generator=gen))
            module.weight.data.copy_(1.0 + 0.2 * torch.randn(n, generator=gen))
            module.bias.data.copy_(0.2 * torch.randn(n, generator=gen))


def reference_and_ours(in_channels: int, seed: int = 0) -> tuple[nn.Module, EfficientNetB0]:
    torch.manual_seed(seed)
    ref = reference_b0(in_channels)
    randomize_batch_norms(ref, seed)
    ours = EfficientNetB0(in_channels)
    ours.load_state_dict(without_fc(ref.state_dict()), strict=True)
    return ref, ours


def random_images(in_channels: int, height: int, width: int, seed: int = 1) -> torch.Tensor:
    return torch.randn(B, in_channels, height, width, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("in_channels", [3, 6])
def test_state_dict_layout_matches_reference_without_fc(in_channels: int) -> None:
    ref_sd = without_fc(reference_b0(in_channels).state_dict())
    ours_sd = EfficientNetB0(in_channels).state_dict()

    assert list(ours_sd) == list(ref_sd)  # same names, same order
    assert {k: v.shape for k, v in ours_sd.items()} == {k: v.shape for k, v in ref_sd.items()}
    assert ours_sd["_conv_stem.weight"].shape == (32, in_channels, 3, 3)
    assert "_blocks.0._expand_conv.weight" not in ours_sd
    assert "_blocks.1._expand_conv.weight" in ours_sd
    assert not any(k.startswith("_fc.") for k in ours_sd)


@pytest.mark.parametrize("in_channels", [3, 6])
def test_parameter_count_matches_reference_without_fc(in_channels: int) -> None:
    ref_params = sum(
        p.numel() for n, p in reference_b0(in_channels).named_parameters() if not n.startswith("_fc.")
    )
    ours_params = sum(p.numel() for p in EfficientNetB0(in_channels).parameters())
    stem_extra = 32 * (in_channels - 3) * 3 * 3  # only the stem sees the input channels

    assert ours_params == ref_params
    assert ours_params == KNOWN_B0_PARAMS_WITHOUT_FC + stem_extra


def test_batch_norm_hyperparameters_match_reference() -> None:
    ref_bns = [m for m in reference_b0(3).modules() if isinstance(m, nn.BatchNorm2d)]
    our_bns = [m for m in EfficientNetB0(3).modules() if isinstance(m, nn.BatchNorm2d)]

    assert len(our_bns) == len(ref_bns) == 49  # stem + head + 16*3 minus block 0's _bn0
    ours = {(m.eps, m.momentum) for m in our_bns}
    assert ours == {(m.eps, m.momentum) for m in ref_bns}  # exact, including 1 - 0.99's rounding
    assert len(ours) == 1
    eps, momentum = ours.pop()
    assert (eps, momentum) == (1e-3, pytest.approx(0.01, abs=1e-15))


@pytest.mark.parametrize(
    ("in_channels", "height", "width", "grid"),
    [(3, 64, 85, (2, 2)), (6, 64, 85, (2, 2)), (3, 96, 128, (3, 4))],
)
def test_eval_features_match_reference(
    in_channels: int, height: int, width: int, grid: tuple[int, int]
) -> None:
    ref, ours = reference_and_ours(in_channels)
    ref.eval()
    ours.eval()
    x = random_images(in_channels, height, width)

    with torch.no_grad():
        expected = ref.extract_features(x)  # default MemoryEfficientSwish
        actual = ours.extract_features(x)

    assert actual.shape == (B, 1280, *grid)
    assert expected.abs().max() > 0.5  # BN stats randomized: the comparison is not on ~0 values
    assert (actual - expected).abs().max().item() <= 1e-5


@pytest.mark.parametrize("in_channels", [3, 6])
def test_pooled_features_match_reference_pipeline(in_channels: int) -> None:
    ref, ours = reference_and_ours(in_channels)
    ref.eval()
    ours.eval()
    x = random_images(in_channels, 64, 85)

    with torch.no_grad():
        expected = ref._dropout(ref._avg_pooling(ref.extract_features(x)).flatten(start_dim=1))
        actual = ours.pooled_features(x)

    assert actual.shape == (B, 1280)
    assert (actual - expected).abs().max().item() <= 1e-5


def test_eval_features_bit_identical_when_reference_uses_silu() -> None:
    # efficientnet_pytorch's non-memory-efficient swish is nn.SiLU: then every op is the same.
    ref, ours = reference_and_ours(6)
    ref.set_swish(memory_efficient=False)
    ref.eval()
    ours.eval()
    x = random_images(6, 64, 85)

    with torch.no_grad():
        assert torch.equal(ours.extract_features(x), ref.extract_features(x))


def test_training_mode_drop_connect_is_active() -> None:
    _, ours = reference_and_ours(3)
    ours.train()
    x = random_images(3, 64, 85)

    with torch.no_grad():
        torch.manual_seed(0)
        first = ours.extract_features(x)
        torch.manual_seed(0)
        same_seed = ours.extract_features(x)
        torch.manual_seed(1)
        other_seed = ours.extract_features(x)

    # Batch statistics are identical across the calls, so only drop-connect draws differ.
    assert torch.equal(first, same_seed)
    assert (first - other_seed).abs().max() > 1e-3


def test_training_mode_matches_reference_draw_for_draw() -> None:
    """Same seed -> same drop-connect masks in the same order, and same BN running-stat updates."""
    ref, ours = reference_and_ours(3)
    ref.set_swish(memory_efficient=False)
    ref.train()
    ours.train()
    x = random_images(3, 64, 85)

    with torch.no_grad():
        torch.manual_seed(123)
        expected = ref.extract_features(x)
        torch.manual_seed(123)
        actual = ours.extract_features(x)

    assert torch.equal(actual, expected)
    ref_sd = without_fc(ref.state_dict())
    assert all(torch.equal(v, ref_sd[k]) for k, v in ours.state_dict().items())


def test_drop_connect_rates_follow_reference_formula() -> None:
    rates = [block.drop_connect_rate for block in EfficientNetB0(3)._blocks]

    assert rates == [0.2 * (float(i) / 16) for i in range(16)]
    assert rates[0] == 0.0
    assert rates[15] == pytest.approx(0.1875)


def test_drop_connect_mask_is_per_sample_zero_or_rescaled() -> None:
    p = 0.25
    torch.manual_seed(0)
    x = torch.rand(4000, 3, 2, 2) + 0.5  # strictly positive, so zeros come only from the mask

    out = drop_connect(x, p, training=True)

    dropped = (out == 0).flatten(1).all(dim=1)
    kept = torch.isclose(out, x / (1.0 - p), rtol=1e-6, atol=0).flatten(1).all(dim=1)
    assert torch.equal(dropped | kept, torch.ones(4000, dtype=torch.bool))  # whole sample, one or the other
    assert not (dropped & kept).any()
    survival = kept.double().mean().item()
    assert survival == pytest.approx(1.0 - p, abs=0.03)  # ~4.4 binomial std at n=4000
    assert torch.equal(drop_connect(x, p, training=False), x)
    assert torch.equal(drop_connect(x, 0.0, training=True), x)
