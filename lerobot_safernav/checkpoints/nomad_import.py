"""Start ``nomad`` from NoMaD weights: the released ``nomad.pth``, its safetensors conversion, or a
LeRobot ``nomad`` checkpoint (folder or Hub repo id).

``nomad.pth`` is a raw state_dict of NoMaD's ``NoMaD`` module (loaded with ``weights_only=True``;
nothing is unpickled). The import is strict: every model tensor is filled; the checkpoint's
``vision_encoder.sa_layer.*`` (the template layer ``nn.TransformerEncoder`` copies, never run) and
the EfficientNet classifiers ``_fc.*`` are skipped by name; anything else missing, unexpected or
mis-shaped stops it with the list of keys, named as the source names them. diffusion_policy's U-Net
names are mapped onto LeRobot's port of it (:func:`nomad_names_to_model`). Settings readable from tensor shapes (context length,
token size, layers, U-Net widths) are checked against the config.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Mapping

import torch

from lerobot_safernav.checkpoints.vint_checkpoint import (
    CheckpointMismatchError,
    load_vint_state_dict,
    match_state_dict,
)
from lerobot_safernav.checkpoints.vint_import import checkpoint_file, policy_folder_state

logger = logging.getLogger(__name__)

KNOWN_UNUSED_NOMAD_KEYS = (
    "vision_encoder.sa_layer.*",
    "vision_encoder.obs_encoder._fc.*",
    "vision_encoder.goal_encoder._fc.*",
)

# diffusion_policy's ConditionalUnet1D -> LeRobot's DiffusionConditionalUnet1d (same layers, other names)
_UNET_RENAMES = (
    (re.compile(r"\.blocks\.0\."), ".conv1."),
    (re.compile(r"\.blocks\.1\."), ".conv2."),
    (re.compile(r"^(noise_pred_net\.(?:down|up)_modules\.\d+\.2)\.conv\."), r"\1."),
)
# ... and back, to name a tensor as the released file names it
_UNET_RENAMES_BACK = (
    (re.compile(r"\.conv1\."), ".blocks.0."),
    (re.compile(r"\.conv2\."), ".blocks.1."),
    (re.compile(r"^(noise_pred_net\.(?:down|up)_modules\.\d+\.2)\.(weight|bias)$"), r"\1.conv.\2"),
)

KeyNamer = Callable[[str], str]


def _renamed(key: str, renames) -> str:
    if key.startswith("noise_pred_net."):
        for pattern, replacement in renames:
            key = pattern.sub(replacement, key)
    return key


def model_name(released_key: str) -> str:
    """A released ``nomad.pth`` tensor name -> this package's ``NoMaDModel`` name (only the U-Net's differ)."""
    return _renamed(released_key, _UNET_RENAMES)


def released_name(model_key: str) -> str:
    """A ``NoMaDModel`` tensor name -> the name the released ``nomad.pth`` gives it (inverse of
    :func:`model_name`)."""
    return _renamed(model_key, _UNET_RENAMES_BACK)


def nomad_names_to_model(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The released NoMaD names -> this package's ``NoMaDModel`` names (only the U-Net differs)."""
    return {model_name(key): tensor for key, tensor in state.items()}


def nomad_state_from_source(source: str) -> tuple[dict[str, torch.Tensor], KeyNamer]:
    """NoMaD tensors under this package's ``NoMaDModel`` names, from ``nomad.pth`` / ``.safetensors``
    (released names, renamed) or a ``nomad`` policy folder or Hub repo id (its EMA weights when it has
    them, as NoMaD deploys those); and the function that gives a model name as the source file names it."""
    path = checkpoint_file(source, "NoMaD")
    if path is not None:
        released = load_vint_state_dict(path, allow_pickle=False)
        in_file = {model_name(key): key for key in released}
        return nomad_names_to_model(released), lambda key: in_file.get(key) or released_name(key)
    state = policy_folder_state(source, ("nomad",), "is not nomad")
    prefix = "ema." if any(k.startswith("ema.") for k in state) else "model."
    model_state = {k.removeprefix(prefix): v for k, v in state.items() if k.startswith(prefix)}
    return model_state, lambda key: prefix + key


def nomad_architecture_differences(state: Mapping[str, torch.Tensor], config) -> list[str]:
    """Settings readable from the tensors that differ from ``config``, as readable lines."""
    found: dict[str, object] = {}
    pos_enc = state.get("vision_encoder.positional_encoding.pos_enc")
    if pos_enc is not None:
        found["context_size"] = pos_enc.shape[1] - 2
        found["obs_encoding_size"] = pos_enc.shape[2]
    layers = {
        int(m.group(1)) for k in state if (m := re.match(r"vision_encoder\.sa_encoder\.layers\.(\d+)\.", k))
    }
    if layers:
        found["mha_num_attention_layers"] = max(layers) + 1
    down = [
        state[f"noise_pred_net.down_modules.{i}.0.conv1.block.0.weight"].shape[0]
        for i in range(8)
        if f"noise_pred_net.down_modules.{i}.0.conv1.block.0.weight" in state
    ]
    if down:
        found["down_dims"] = down
    return [
        f"{name}: checkpoint {value} vs config {list(getattr(config, name)) if name == 'down_dims' else getattr(config, name)}"
        for name, value in found.items()
        if (list(getattr(config, name)) if name == "down_dims" else getattr(config, name)) != value
    ]


def load_nomad_weights(model: torch.nn.Module, config, source: str) -> None:
    """Strictly load NoMaD tensors from ``source`` into a ``NoMaDModel``."""
    state, file_name = nomad_state_from_source(source)
    differences = nomad_architecture_differences(state, config)
    target = model.state_dict()
    try:
        selected = match_state_dict(
            state,
            {k: v.shape for k, v in target.items()},
            skip_patterns=KNOWN_UNUSED_NOMAD_KEYS,
            source_name=source,
        )
    except CheckpointMismatchError as error:
        summary = f"Architecture differences: {'; '.join(differences)}.\n" if differences else ""
        # The keys as the user's file names them: the U-Net's renamed names are found in no file.
        raise CheckpointMismatchError(
            error.source_name,
            sorted(map(file_name, error.missing)),
            sorted(map(file_name, error.unexpected)),
            sorted((file_name(key), found, expected) for key, found, expected in error.mismatched),
            summary,
            kind="NoMaD",
        ) from None
    if differences:
        raise ValueError(f"NoMaD checkpoint {source} has another architecture: " + "; ".join(differences))
    model.load_state_dict(selected, strict=True)
    config.initialized_from = (
        f"{source} (NoMaD, {len(selected)} tensors; assumed mha_num_attention_heads="
        f"{config.mha_num_attention_heads} and len_traj_pred={config.len_traj_pred}, which no tensor shape shows)"
    )
    # Loaded once: a saved policy carries the weights, so from_pretrained must not need the source again.
    config.nomad_checkpoint = None
    logger.info("initialized from %s", config.initialized_from)
