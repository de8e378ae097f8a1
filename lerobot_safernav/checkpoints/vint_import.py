"""Start ``safernav`` or ``vint`` from ViNT weights, and write a policy folder of any registered type
from its initial checkpoint (:func:`write_policy_folder`; ``--as nomad`` of the ``safernav-import-vint``
command, ``import_command``, takes NoMaD's weights, read by ``nomad_import``).

Sources: the released ``vint.pth`` (a pickled training checkpoint: it must come from a trusted source,
since unpickling runs code), its one-time safetensors conversion (recommended:
``safernav-import-vint vint.pth vint.safetensors --as safetensors``), or a LeRobot ``vint``
checkpoint (a ``pretrained_model`` folder or a Hub repo id).

The import is strict: every backbone tensor is filled, ViNT's known unused tensors are skipped by
name, and anything else missing, unexpected or mis-shaped stops it with the list of keys. Settings
readable from tensor shapes (layers, token size, context length, waypoints) are checked against the
config; the attention head count cannot be read, so the one assumed is written into the config.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path

import torch
from safetensors.torch import load_file

from lerobot_safernav.checkpoints.sources import (  # noqa: F401 (re-exported)
    POSITIONAL_ENCODING_KEYS,
    check_policy_files,
    checkpoint_file,
    policy_folder,
    recorded_settings,
    source_image_encoder,
    tensor_shapes,
)
from lerobot_safernav.checkpoints.vint_checkpoint import (
    KNOWN_UNUSED_VINT_KEYS,
    CheckpointMismatchError,
    infer_vint_architecture,
    load_vint_state_dict,
    match_state_dict,
)
from lerobot_safernav.policies.registry import POLICIES, policy_spec

logger = logging.getLogger(__name__)

VINT_HEAD_PATTERNS = ("dist_predictor.*", "action_predictor.*")


def policy_types_with_vint_backbone() -> tuple[str, ...]:
    """The registered policy types whose saved weights hold ViNT's backbone (``policies.registry``)."""
    return tuple(t for t, spec in POLICIES.items() if spec.vint_backbone)


def vint_names_from_policy_state(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A ``vint``/``safernav`` policy state_dict -> ViNT's names (``model.backbone.X`` -> ``X``,
    ``model.dist_predictor.*`` -> ``dist_predictor.*``); SAFER-Nav's own modules are left out."""
    renamed = {}
    for key, tensor in state.items():
        for prefix in ("model.backbone.", "model.dist_predictor.", "model.action_predictor."):
            if key.startswith(prefix):
                renamed[key.removeprefix("model.").removeprefix("backbone.")] = tensor
    return renamed


def policy_folder_state(source: str, accepted: tuple[str, ...], refusal: str) -> dict[str, torch.Tensor]:
    """The saved tensors of a LeRobot policy folder or Hub repo id whose type is one of ``accepted``
    (else ``ValueError`` "<config>: policy type '<type>' <refusal>")."""
    folder = policy_folder(source)
    check_policy_files(folder)
    config_file, weights = folder / "config.json", folder / "model.safetensors"
    policy_type = json.loads(config_file.read_text()).get("type")
    if policy_type not in accepted:
        raise ValueError(f"{config_file}: policy type '{policy_type}' {refusal}")
    return load_file(str(weights))


def check_image_encoder(source: str, config, what: str = "ViNT") -> None:
    """Refuse, in one line that names the fix, a source whose image encoder is not ``config``'s: the
    tensors of one encoder cannot fill the other, and their key lists would not say why. ``what``
    names the checkpoint's kind in the message."""
    found = source_image_encoder(source)
    if found != config.image_encoder:
        raise ValueError(
            f"{what} checkpoint {source} was built with image_encoder '{found}' but this policy has "
            f"'{config.image_encoder}'; pass --policy.image_encoder={found}"
        )


def vint_state_from_source(source: str) -> dict[str, torch.Tensor]:
    """ViNT-named tensors from a checkpoint file, a LeRobot policy folder or a Hub repo id."""
    path = checkpoint_file(source, "ViNT")
    if path is not None:
        return load_vint_state_dict(path)
    state = policy_folder_state(source, policy_types_with_vint_backbone(), "has no ViNT backbone")
    return vint_names_from_policy_state(state)


def architecture_differences(state: Mapping[str, torch.Tensor], config) -> list[str]:
    """The settings readable from tensor shapes that differ from ``config``, as readable lines."""
    if "action_predictor.0.weight" not in state:  # a safernav checkpoint has no ViNT action head
        state = {**state, "action_predictor.0.weight": torch.empty(config.len_traj_pred * 4, 1)}
    try:
        found = infer_vint_architecture(state)
    except ValueError as error:
        return [str(error)]
    differences = [
        f"{name}: checkpoint {found[name]} vs config {getattr(config, name)}"
        for name in (
            "mha_num_attention_layers",
            "obs_encoding_size",
            "context_size",
            "mha_ff_dim_factor",
            "len_traj_pred",
        )
        if found[name] != getattr(config, name)
    ]
    if found.get("late_fusion"):
        differences.append(
            "the checkpoint's goal encoder takes 3 channels (late fusion); only early fusion is supported"
        )
    return differences


def load_vint_weights(
    module: torch.nn.Module, config, source: str, *, with_heads: bool, prefix: str = ""
) -> None:
    """Strictly load ViNT tensors from ``source`` into ``module`` (whose names are ViNT's after ``prefix``)."""
    check_image_encoder(source, config)
    state = vint_state_from_source(source)
    differences = architecture_differences(state, config)
    module_key = {k.removeprefix(prefix): k for k in module.state_dict()}
    target = {name: module.state_dict()[key] for name, key in module_key.items()}
    skip = KNOWN_UNUSED_VINT_KEYS + (() if with_heads else VINT_HEAD_PATTERNS)
    try:
        selected = match_state_dict(
            state, {k: v.shape for k, v in target.items()}, skip_patterns=skip, source_name=source
        )
    except CheckpointMismatchError as error:
        summary = f"Architecture differences: {'; '.join(differences)}.\n" if differences else ""
        raise CheckpointMismatchError(
            error.source_name, error.missing, error.unexpected, error.mismatched, summary, kind="ViNT"
        ) from None
    if differences:
        raise ValueError(f"ViNT checkpoint {source} has another architecture: " + "; ".join(differences))
    module.load_state_dict({module_key[k]: v for k, v in selected.items()}, strict=True)
    config.initialized_from = (
        f"{source} (ViNT {'backbone and heads' if with_heads else 'backbone'}, {len(selected)} tensors; "
        f"assumed mha_num_attention_heads={config.mha_num_attention_heads}, which no tensor shape shows)"
    )
    # Loaded once: a saved policy carries the weights, so from_pretrained must not need the source again.
    config.vint_checkpoint = None
    logger.info("initialized from %s", config.initialized_from)


def start_safernav_from_vint(model, config, source: str) -> None:
    """SAFER-Nav's start (§4.5): ViNT backbone loaded, observation encoder copied into the segmentation
    encoder; ViNT's heads are skipped, so SAFER-Nav's heads and new branches keep their fresh
    initialization. The caller freezes the backbone."""
    load_vint_weights(model.backbone, config, source, with_heads=False)
    model.init_seg_encoder_from_obs_encoder()


def start_safernav_from_gnm(model, config, source: str) -> None:
    """SAFER-Nav on GNM's backbone (``backbone='gnm'``): the ``gnm`` checkpoint's encoders and MLP to z
    fill ``model.backbone`` strictly; its heads are skipped, so SAFER-Nav's heads and new branches keep
    their fresh initialization (as from ViNT, §4.5). The caller freezes the backbone."""
    count = load_policy_tensors(
        model.backbone,
        config,
        source,
        "gnm",
        skip_patterns=VINT_HEAD_PATTERNS,
        refusal="is not a gnm checkpoint (backbone='gnm' takes one)",
    )
    config.initialized_from = f"{source} (GNM backbone, {count} tensors)"
    # Loaded once: a saved policy carries the weights, so from_pretrained must not need the source again.
    config.vint_checkpoint = None
    logger.info("initialized from %s", config.initialized_from)


def start_vint_from_checkpoint(model, config, source: str) -> None:
    """ViNT backbone and heads from a ViNT checkpoint."""
    load_vint_weights(model, config, source, with_heads=True, prefix="backbone.")


def load_policy_tensors(
    module: torch.nn.Module,
    config,
    source: str,
    policy_type: str,
    skip_patterns: tuple[str, ...] = KNOWN_UNUSED_VINT_KEYS,
    refusal: str | None = None,
) -> int:
    """Fill every tensor of ``module`` strictly from a saved ``policy_type`` policy (folder or Hub repo
    id) whose ``model.`` names match ``module``'s; keys matching ``skip_patterns`` may be left out, any
    other mismatch names its keys; another policy type is refused with ``refusal``. Returns the number
    of tensors loaded."""
    check_image_encoder(source, config, what=policy_type)
    state = policy_folder_state(source, (policy_type,), refusal or f"is not a {policy_type} checkpoint")
    state = {k.removeprefix("model."): v for k, v in state.items()}
    target = module.state_dict()
    selected = match_state_dict(
        state, {k: v.shape for k, v in target.items()}, skip_patterns=skip_patterns, source_name=source
    )
    module.load_state_dict(selected, strict=True)
    return len(selected)


def start_from_policy_checkpoint(model, config, source: str, policy_type: str) -> None:
    """Every tensor of ``model`` from a saved ``policy_type`` policy (folder or Hub repo id), strictly:
    a mismatch names its keys. For the types trained only in this package (``gnm``)."""
    count = load_policy_tensors(model, config, source, policy_type)
    config.initialized_from = f"{source} ({policy_type}, {count} tensors)"
    # Loaded once: a saved policy carries the weights, so from_pretrained must not need the source again.
    setattr(config, policy_spec(policy_type).initial_checkpoint_field, None)


def write_policy_folder(source: str, out_dir: Path, policy_type: str, **config_overrides) -> Path:
    """Build a policy of a registered type (``vint``, ``safernav``, ``nomad``, ...) from ``source``, given
    in its initial-checkpoint field, and save it (weights, config, processors) as a LeRobot
    ``pretrained_model`` folder."""
    from lerobot.policies.factory import get_policy_class

    from lerobot_safernav.schema import policy_features

    inputs, outputs = policy_features()  # a policy that reads no masks drops them (validate_features)
    spec = policy_spec(policy_type)
    config_class, checkpoint_field = spec.config_class, spec.initial_checkpoint_field
    config = config_class(
        input_features=inputs,
        output_features=outputs,
        device="cpu",
        **{checkpoint_field: source},
        **config_overrides,
    )
    policy = get_policy_class(policy_type)(config)
    policy.save_pretrained(out_dir)
    from lerobot_safernav.policies.processor_navigation import make_navigation_pre_post_processors

    pre, post = make_navigation_pre_post_processors(config)
    pre.save_pretrained(out_dir)
    post.save_pretrained(out_dir)
    return out_dir
