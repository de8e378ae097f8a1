"""Random-init navigation policies (``safernav``, ``vint``, ``gnm``, ``nomad``) whose outputs depend on their
inputs, for tests, benchmarks and smoke runs without a checkpoint.

A freshly initialised EfficientNet-B0 in eval mode uses BatchNorm running statistics of mean 0 and
variance 1; with PyTorch's default convolution init the activations then shrink block after block,
and at 64x85 the final features are ~1e-12: every frame and every goal gives the same tokens, so
any comparison of two code paths passes vacuously (and tiny values can hit slow denormal
arithmetic). :func:`calibrate_batchnorm` sets every BatchNorm's running statistics to those of a
random batch, as a short training run would, so activations are O(1) and inputs matter.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from lerobot_safernav import schema


@torch.no_grad()
def calibrate_batchnorm(model: nn.Module, batch: int = 4, seed: int = 0) -> nn.Module:
    """Set the BatchNorm running statistics of a ``SaferNavModel`` / ``ViNTModel`` / ``GNMModel`` from one
    forward pass on random inputs (normalized-image-like RGB, random binary masks); returns it in eval
    mode."""
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if not norms:  # e.g. nomad (GroupNorm): nothing to calibrate
        return model.eval()
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average: one pass sets the statistics to the batch's
    generator = torch.Generator().manual_seed(seed)
    backbone = getattr(model, "backbone", model)  # GNM has no ViNT backbone: the whole network
    height, width = schema.DEFAULT_IMAGE_SIZE
    if hasattr(model, "config"):
        # SAFER-Nav's config, not its backbone, holds the context size (a GNM backbone keeps none).
        frames = model.config.context_size + 1
        height, width = model.config.image_height, model.config.image_width
    else:
        frames = backbone.context_size + 1
    context = torch.randn(batch, frames, 3, height, width, generator=generator)
    goal = torch.randn(batch, 3, height, width, generator=generator)
    model.train()
    if model.uses_masks:
        masks = (torch.rand(batch, frames, 1, height, width, generator=generator) > 0.4).float()
        # Through the sub-modules, not model(...), so a frozen backbone's no_grad wrapper is irrelevant.
        backbone(context, goal)
        model.seg_branch(masks)
    else:
        backbone(context, goal)
    for m, momentum in zip(norms, momenta):
        m.momentum = momentum
    return model.eval()


def random_policy(kind: str = "safernav", seed: int = 0, **config_overrides):
    """A random-init policy of type ``kind`` (safernav, vint, gnm, nomad) with calibrated BatchNorm, in eval
    mode."""
    from lerobot.policies.factory import get_policy_class

    torch.manual_seed(seed)
    policy_class = get_policy_class(kind)
    inputs, outputs = schema.policy_features()  # a policy that reads no masks drops them (validate_features)
    config_overrides.setdefault("device", "cpu")
    if "allow_random_backbone" in {f.name for f in dataclasses.fields(policy_class.config_class)}:
        config_overrides.setdefault("allow_random_backbone", True)  # random on purpose
    policy = policy_class(
        policy_class.config_class(input_features=inputs, output_features=outputs, **config_overrides)
    )
    calibrate_batchnorm(policy.model, seed=seed)
    return policy.eval()
