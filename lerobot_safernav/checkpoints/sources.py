"""What an initial checkpoint is and what it records, read without loading it: a checkpoint file of
tensors or a LeRobot policy folder (or Hub repo id), its image encoder, its tensors' shapes and the
settings a new policy takes from it. Free of the policy registry, so the policy configs can read a
checkpoint's settings while they are built (``configuration_navigation``), and of torch, so the
console scripts refuse a source that cannot exist before torch loads."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

POLICY_FILES = ("config.json", "model.safetensors")
"""The files of a LeRobot ``pretrained_model`` folder that loading a policy needs."""


def policy_folder(source: str) -> Path:
    """A local ``pretrained_model`` folder, or the Hub snapshot of a repo id (cached copies work offline)."""
    path = Path(source)
    if path.is_dir():
        return path
    from huggingface_hub import snapshot_download

    return Path(snapshot_download(repo_id=source, allow_patterns=list(POLICY_FILES)))


def check_policy_files(folder: Path) -> None:
    """Refuse (``FileNotFoundError``) a folder that lacks one of :data:`POLICY_FILES`."""
    for name in POLICY_FILES:
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder} is not a LeRobot policy folder: {name} is missing")


def check_policy_source(source: str, what: str) -> None:
    """Refuse (``FileNotFoundError``) a ``source`` that no loader could read: a folder without
    :data:`POLICY_FILES`, or, naming ``what``, neither a folder nor a valid Hub repo id. A valid repo id
    passes; loading it says whether it exists."""
    if Path(source).is_dir():
        check_policy_files(Path(source))
        return
    from huggingface_hub.errors import HFValidationError
    from huggingface_hub.utils import validate_repo_id

    try:
        validate_repo_id(source)
    except HFValidationError:
        raise FileNotFoundError(
            f"{what} '{source}' is neither a folder nor a Hub repo id: check the path"
        ) from None


def checkpoint_file(source: str, what: str) -> Path | None:
    """``source`` as a checkpoint file, or None when it names a policy folder or Hub repo id; a source
    that looks like a file path (``.pth``, ``.pt``, ``.safetensors``, ``./``, ``/``) but does not exist
    raises, naming the ``what`` checkpoint."""
    path = Path(source)
    if path.is_file():
        return path
    if not path.exists() and (
        source.endswith((".pth", ".pt", ".safetensors")) or source.startswith((".", "/"))
    ):
        raise FileNotFoundError(f"{what} checkpoint '{source}' does not exist")
    return None


def source_image_encoder(source: str) -> str:
    """The image encoder ``source`` was built with: a policy folder's ``image_encoder`` (folders saved
    before the option existed are EfficientNet-B0), and EfficientNet-B0 for ViNT's own files."""
    if checkpoint_file(source, "ViNT") is not None:
        return "efficientnet-b0"
    config_file = policy_folder(source) / "config.json"
    if not config_file.is_file():
        return "efficientnet-b0"  # policy_folder_state names the missing file
    return json.loads(config_file.read_text()).get("image_encoder", "efficientnet-b0")


# The positional encodings of ViNT's and NoMaD's transformers, (1, context_size + 2, d): the one
# setting a checkpoint file of tensors records.
POSITIONAL_ENCODING_KEYS = (
    "decoder.positional_encoding.pos_enc",
    "vision_encoder.positional_encoding.pos_enc",
)


def tensor_shapes(path: Path) -> dict[str, tuple[int, ...]]:
    """Name -> shape of the tensors of a checkpoint file; {} for a file that holds more than tensors
    (the released vint.pth): the settings are not read from it, and its loader says what it holds."""
    if path.suffix == ".safetensors":
        from safetensors import SafetensorError, safe_open

        try:
            with safe_open(str(path), "pt") as tensors:
                return {key: tuple(tensors.get_slice(key).get_shape()) for key in tensors.keys()}  # noqa: SIM118
        except SafetensorError:
            return {}
    from lerobot_safernav.checkpoints.vint_checkpoint import load_vint_state_dict

    try:
        state = load_vint_state_dict(path, allow_pickle=False)
    except ValueError:
        return {}
    return {key: tuple(tensor.shape) for key, tensor in state.items()}


def recorded_settings(source: str, names: tuple[str, ...]) -> dict[str, Any]:
    """The settings among ``names`` that an initial checkpoint records: a policy folder's (or Hub repo
    id's) ``config.json`` values (``image_encoder`` EfficientNet-B0 in folders saved before the option
    existed); a checkpoint file's context size (its positional encoding) and encoder (ViNT's and
    NoMaD's released EfficientNet-B0). A source that cannot be read records nothing: loading it
    later says why."""
    try:
        path = checkpoint_file(source, "initial")
        if path is not None:
            shapes = tensor_shapes(path)
            found: dict[str, Any] = {"image_encoder": source_image_encoder(source)}
            key = next((k for k in POSITIONAL_ENCODING_KEYS if k in shapes), None)
            if key is not None and len(shapes[key]) == 3:
                found["context_size"] = shapes[key][1] - 2
        else:
            saved = json.loads((policy_folder(source) / "config.json").read_text())
            found = {"image_encoder": "efficientnet-b0", **{k: v for k, v in saved.items() if v is not None}}
    except (OSError, ValueError):  # missing, not on the Hub, not JSON: the loader names the problem
        return {}
    return {name: found[name] for name in names if name in found}
