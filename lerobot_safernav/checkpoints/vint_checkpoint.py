"""Read ViNT checkpoints and match their tensors against a model, without ViNT's code.

The released ``vint.pth`` is not a state_dict: ViNT's training loop saves
``{"epoch", "model", "optimizer", "avg_total_test_loss", "scheduler"}`` where ``"model"``
is the whole pickled ``nn.Module`` (``vint_train.models.vint.vint.ViNT``, possibly inside
``nn.DataParallel``). Unpickling it normally needs ``vint_train``, ``efficientnet_pytorch``
and ``warmup_scheduler`` importable. :func:`load_vint_state_dict` instead maps every class
of those packages to a stub, so only torch's own classes are rebuilt, and reads the
tensors out through the stub module's ``state_dict()``.

Security: unpickling (``weights_only=False``) can run arbitrary code embedded in the file.
Stubbing the foreign classes does not make it safe; only load a ``vint.pth`` from a source
you trust (the ViNT authors' release), and convert it once to safetensors
(:func:`save_state_dict_safetensors`) so later loads never unpickle.

This module is pure loading and key/shape matching: no policy code and no global state.
"""

from __future__ import annotations

import fnmatch
import io
import logging
import pickle
import re
import types
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

logger = logging.getLogger(__name__)

# Packages whose classes appear in ViNT/NoMaD training pickles and are not installed
# (efficientnet_pytorch may be, as a test dependency; it is stubbed all the same so the
# result never depends on what happens to be importable). torch.optim objects (optimizer,
# LR schedulers) are stubbed too: we never use them, and their __setstate__ varies across
# torch versions.
FOREIGN_MODULE_PREFIXES: tuple[str, ...] = (
    "vint_train",
    "efficientnet_pytorch",
    "warmup_scheduler",
    "diffusion_policy",
    "torch.optim",
)

# Foreign classes known not to be nn.Modules (everything else foreign is stubbed as one).
_PLAIN_OBJECT_CLASSES = frozenset(
    {
        "efficientnet_pytorch.utils.GlobalParams",  # namedtuples
        "efficientnet_pytorch.utils.BlockArgs",
    }
)
_PLAIN_OBJECT_PREFIXES = ("warmup_scheduler", "torch.optim")

# fnmatch patterns of tensors in vint.pth that no part of ViNT's forward uses.
KNOWN_UNUSED_VINT_KEYS: tuple[str, ...] = (
    # nn.TransformerEncoder deep-copies the layer it is given; ViNT also keeps the original.
    "decoder.sa_layer.*",
    # ImageNet classifier heads of the two EfficientNet encoders.
    "obs_encoder._fc.*",
    "goal_encoder._fc.*",
)

_MODULE_PREFIX = "module."  # added by nn.DataParallel / DistributedDataParallel state_dicts


# --------------------------------------------------------------------------- unpickling


def _is_foreign(module_name: str) -> bool:
    return any(module_name == p or module_name.startswith(p + ".") for p in FOREIGN_MODULE_PREFIXES)


def _is_plain_object(module_name: str, class_name: str) -> bool:
    if f"{module_name}.{class_name}" in _PLAIN_OBJECT_CLASSES:
        return True
    return any(module_name == p or module_name.startswith(p + ".") for p in _PLAIN_OBJECT_PREFIXES)


class StubModule(nn.Module):
    """Stands in for a foreign ``nn.Module`` class when unpickling.

    nn.Module pickles as its ``__dict__`` (``_parameters``, ``_buffers``, ``_modules``, ...),
    and ``nn.Module.__setstate__`` restores it, so ``state_dict()`` on the stub returns the
    original tensors under the original names. Its ``forward`` is not available.
    """

    def __new__(cls, *args: Any, **kwargs: Any) -> StubModule:
        # NEWOBJ passes the class's __getnewargs__; we have no use for them.
        return super().__new__(cls)

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__()

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, dict) and "_modules" in state:
            super().__setstate__(state)
        else:
            # Not module state after all (a foreign plain class we did not anticipate):
            # keep it without failing, it is never used as a module.
            self.__dict__["_pickled_state"] = state


class StubObject:
    """Stands in for a foreign non-module class (scheduler, optimizer, namedtuple) when unpickling."""

    def __new__(cls, *args: Any, **kwargs: Any) -> StubObject:
        obj = super().__new__(cls)
        obj.__dict__["_pickled_args"] = args
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            self.__dict__["_pickled_state"] = state


def _make_stub_class(module_name: str, class_name: str) -> type:
    base = StubObject if _is_plain_object(module_name, class_name) else StubModule
    # Keep the original name visible in reprs and error messages.
    return type(class_name, (base,), {"__module__": f"stub:{module_name}", "__qualname__": class_name})


class StubbingUnpickler(pickle.Unpickler):
    """Unpickler that resolves classes of :data:`FOREIGN_MODULE_PREFIXES` to stubs.

    Everything else (torch, numpy, collections, builtins) resolves normally. A fresh
    stub class is made per unpickler, so no state survives between loads.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._stubs: dict[tuple[str, str], type] = {}

    def find_class(self, module_name: str, name: str) -> Any:
        if not _is_foreign(module_name):
            return super().find_class(module_name, name)
        key = (module_name, name)
        if key not in self._stubs:
            self._stubs[key] = _make_stub_class(module_name, name)
        return self._stubs[key]


def stubbing_pickle_module() -> types.ModuleType:
    """A ``pickle_module`` for torch.load: our Unpickler, ``load`` for the legacy format."""
    module = types.ModuleType("lerobot_safernav_stub_pickle")
    module.Unpickler = StubbingUnpickler  # type: ignore[attr-defined]
    module.load = lambda file, **kwargs: StubbingUnpickler(file, **kwargs).load()  # type: ignore[attr-defined]
    module.loads = lambda data, **kwargs: StubbingUnpickler(io.BytesIO(data), **kwargs).load()  # type: ignore[attr-defined]
    return module


# --------------------------------------------------------------------------- loading


def _is_tensor_dict(obj: Any) -> bool:
    return (
        isinstance(obj, Mapping)
        and len(obj) > 0
        and all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in obj.items())
    )


def _strip_module_prefix(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Drop the ``module.`` prefix when every key has it (a DataParallel-wrapped state_dict)."""
    if state_dict and all(k.startswith(_MODULE_PREFIX) for k in state_dict):
        return {k[len(_MODULE_PREFIX) :]: v for k, v in state_dict.items()}
    return dict(state_dict)


def _module_state_dict(module: nn.Module) -> dict[str, torch.Tensor]:
    if isinstance(module, (nn.DataParallel, nn.parallel.DistributedDataParallel)):
        module = module.module
    return _strip_module_prefix(module.state_dict())


def _describe_structure(obj: Any) -> str:
    if isinstance(obj, Mapping):
        keys = ", ".join(repr(k) for k in list(obj)[:20])
        more = f" (+{len(obj) - 20} more)" if len(obj) > 20 else ""
        return f"a dict with top-level keys [{keys}]{more}"
    return f"an object of type {type(obj).__module__}.{type(obj).__qualname__}"


def _state_dict_from_loaded(obj: Any, path: Path) -> dict[str, torch.Tensor]:
    """Find the tensors in whatever torch.load returned (see :func:`load_vint_state_dict`)."""
    if isinstance(obj, nn.Module):
        return _module_state_dict(obj)
    if _is_tensor_dict(obj):
        return _strip_module_prefix(obj)
    if isinstance(obj, Mapping):
        for key in ("model", "state_dict"):
            inner = obj.get(key)
            if isinstance(inner, nn.Module):
                return _module_state_dict(inner)
            if _is_tensor_dict(inner):
                return _strip_module_prefix(inner)
    raise ValueError(
        f"Unrecognized checkpoint structure in {path}: found {_describe_structure(obj)}. "
        "Expected a state_dict (str -> Tensor), a dict with a 'model' or 'state_dict' entry "
        "holding an nn.Module or a state_dict, or a pickled nn.Module."
    )


def _torch_load_weights_only(path: Path) -> Any:
    return torch.load(path, map_location="cpu", weights_only=True)


def _torch_load_with_stubs(path: Path) -> Any:
    return torch.load(path, map_location="cpu", weights_only=False, pickle_module=stubbing_pickle_module())


def _load_torch_file(path: Path, allow_pickle: bool) -> Any:
    """torch.load with weights_only=True, else (if allowed) with foreign classes stubbed."""
    try:
        return _torch_load_weights_only(path)
    except pickle.UnpicklingError as weights_only_error:  # torch's "Weights only load failed"
        if not allow_pickle:
            raise ValueError(
                f"{path} holds Python objects besides tensors (e.g. a pickled nn.Module, as in the "
                "released vint.pth) and allow_pickle=False. Convert a trusted copy once to "
                "safetensors, or pass allow_pickle=True."
            ) from weights_only_error
    except Exception as error:  # not a torch file at all; torch's errors do not name the file
        raise ValueError(f"could not read {path} as a torch checkpoint: {error!r}") from error
    logger.info("%s is not a plain state_dict; unpickling it with foreign classes stubbed", path)
    try:
        return _torch_load_with_stubs(path)
    except Exception as error:
        raise ValueError(f"could not read {path} as a torch checkpoint: {error!r}") from error


def load_vint_state_dict(path: str | Path, *, allow_pickle: bool = True) -> dict[str, torch.Tensor]:
    """Load the tensors of a ViNT checkpoint as a flat ``{name: tensor}`` dict on CPU.

    Accepted files:

    1. the released ViNT training format (``vint.pth``): a dict whose ``"model"`` is a
       pickled ``ViNT`` module, possibly ``nn.DataParallel``-wrapped. Foreign classes are
       stubbed (see :class:`StubbingUnpickler`); ``vint_train``, ``efficientnet_pytorch``
       and ``warmup_scheduler`` need not be installed;
    2. a plain state_dict ``.pth``, possibly under a ``"state_dict"`` or ``"model"`` key
       and/or with ``module.`` prefixes (stripped). Loaded with ``weights_only=True``;
    3. ``.safetensors`` (what :func:`save_state_dict_safetensors` writes).

    Args:
        path: checkpoint file.
        allow_pickle: if False, refuse files that need full unpickling (format 1) instead
            of falling back to it.

    Security: format 1 is unpickled with ``weights_only=False``, which can execute code
    from the file. Use it only on a trusted ``vint.pth`` and convert that once to
    safetensors.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file holds no recognizable set of tensors (names the top-level
            keys found), or it needs unpickling and ``allow_pickle`` is False.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ViNT checkpoint not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        try:
            return dict(load_file(str(path), device="cpu"))
        except Exception as error:  # safetensors' errors do not name the file
            raise ValueError(f"could not read {path} as safetensors: {error!r}") from error
    return _state_dict_from_loaded(_load_torch_file(path, allow_pickle), path)


def save_state_dict_safetensors(state_dict: Mapping[str, torch.Tensor], path: str | Path) -> None:
    """Write tensors to ``.safetensors`` (the one-time conversion of a pickled ``vint.pth``).

    Tensors are cloned contiguous so views and shared storages (which safetensors
    refuses) are written as independent arrays.
    """
    from safetensors.torch import save_file

    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in state_dict.items()}
    save_file(tensors, str(path), metadata={"format": "pt"})


# --------------------------------------------------------------------------- matching


class CheckpointMismatchError(ValueError):
    """The checkpoint's tensors do not cover / fit the model. Lists every offending key; ``kind`` is
    the kind of checkpoint that was being loaded ("ViNT", "NoMaD"), empty when not known."""

    def __init__(
        self,
        source_name: str,
        missing: list[str],
        unexpected: list[str],
        mismatched: list[tuple[str, tuple[int, ...], tuple[int, ...]]],
        preamble: str = "",
        kind: str = "",
    ) -> None:
        self.source_name = source_name
        self.missing = missing
        self.unexpected = unexpected
        self.mismatched = mismatched  # (key, checkpoint shape, model shape)
        self.kind = kind
        super().__init__(preamble + _format_mismatch(source_name, missing, unexpected, mismatched))


def _format_mismatch(
    source_name: str,
    missing: list[str],
    unexpected: list[str],
    mismatched: list[tuple[str, tuple[int, ...], tuple[int, ...]]],
) -> str:
    lines = [
        f"Checkpoint {source_name} does not match the model: {len(missing)} missing, "
        f"{len(unexpected)} unexpected, {len(mismatched)} shape mismatches."
    ]
    if missing:
        lines.append(f"Missing from the checkpoint ({len(missing)}):")
        lines.extend(f"  {k}" for k in missing)
    if unexpected:
        lines.append(f"Unexpected in the checkpoint ({len(unexpected)}):")
        lines.extend(f"  {k}" for k in unexpected)
    if mismatched:
        lines.append(f"Shape mismatches ({len(mismatched)}):")
        lines.extend(f"  {k}: checkpoint {list(src)} vs model {list(exp)}" for k, src, exp in mismatched)
    return "\n".join(lines)


def matches_any(key: str, patterns: Iterable[str]) -> bool:
    return any(fnmatch.fnmatchcase(key, p) for p in patterns)


def match_state_dict(
    source: Mapping[str, torch.Tensor],
    expected: Mapping[str, torch.Size | tuple[int, ...]],
    *,
    skip_patterns: Iterable[str] = KNOWN_UNUSED_VINT_KEYS,
    source_name: str = "<checkpoint>",
) -> dict[str, torch.Tensor]:
    """The subset of ``source`` to load into a model whose tensors have ``expected`` shapes.

    Keys the model does not have but that match ``skip_patterns`` (fnmatch) are dropped
    and counted in an INFO log line. Anything else that does not line up is an error:
    every missing key, unexpected key and shape mismatch is collected, sorted and raised
    together, so one failed load shows the whole problem.

    Raises:
        CheckpointMismatchError: naming ``source_name`` and listing all problems.
    """
    patterns = tuple(skip_patterns)
    missing = sorted(k for k in expected if k not in source)
    unexpected: list[str] = []
    mismatched: list[tuple[str, tuple[int, ...], tuple[int, ...]]] = []
    skipped = 0
    selected: dict[str, torch.Tensor] = {}
    for key in sorted(source):
        tensor = source[key]
        if key in expected:
            if tuple(tensor.shape) == tuple(expected[key]):
                selected[key] = tensor
            else:
                mismatched.append((key, tuple(tensor.shape), tuple(expected[key])))
        elif matches_any(key, patterns):
            skipped += 1
        else:
            unexpected.append(key)
    if missing or unexpected or mismatched:
        raise CheckpointMismatchError(source_name, missing, unexpected, mismatched)
    logger.info(
        "%s: loading %d tensors, skipped %d known-unused tensors (%s)",
        source_name,
        len(selected),
        skipped,
        ", ".join(patterns),
    )
    return selected


# --------------------------------------------------------------------------- architecture

_DECODER_LAYER_RE = re.compile(r"^decoder\.sa_decoder\.layers\.(\d+)\.")
NUM_ACTION_PARAMS = 4  # (dx, dy, cos, sin) per waypoint: ViNT with learn_angle=True


def _require(state_dict: Mapping[str, torch.Tensor], key: str) -> torch.Tensor:
    if key not in state_dict:
        raise ValueError(f"cannot infer the ViNT architecture: tensor {key!r} is not in the checkpoint")
    return state_dict[key]


# The goal encoder's first convolution: EfficientNet-B0's, MobileNetV3-Small's, conv4's.
GOAL_STEM_KEYS = (
    "goal_encoder._conv_stem.weight",
    "goal_encoder.features.0.0.weight",
    "goal_encoder.features.0.weight",
)


def infer_vint_architecture(state_dict: Mapping[str, torch.Tensor]) -> dict[str, Any]:
    """ViNT hyper-parameters that can be read off tensor shapes.

    Returns a dict with ViNT's config names:

    * ``mha_num_attention_layers``: count of ``decoder.sa_decoder.layers.N``;
    * ``obs_encoding_size``: rows of ``compress_obs_enc.weight``;
    * ``context_size``: ``decoder.positional_encoding.pos_enc`` is (1, context+2, d);
    * ``mha_ff_dim_factor``: feed-forward width / embedding width of decoder layer 0;
    * ``len_traj_pred``: rows of ``action_predictor.0.weight`` / 4 (assumes
      ``learn_angle=True``, as in the released checkpoints);
    * ``goal_encoder_in_channels``: input channels of the goal encoder's stem (``GOAL_STEM_KEYS``);
      6 means early fusion (current frame stacked with the goal), 3 late fusion;
    * ``late_fusion``: ``goal_encoder_in_channels == 3``.

    The number of attention heads (``mha_num_attention_heads``, 4 in vint.yaml) cannot
    be inferred: it changes no tensor shape, so it must come from the config.

    Raises:
        ValueError: a tensor needed for one of the numbers is missing or has an
            inconsistent shape.
    """
    layer_ids = {int(m.group(1)) for k in state_dict if (m := _DECODER_LAYER_RE.match(k))}
    if not layer_ids:
        raise ValueError("cannot infer the ViNT architecture: no decoder.sa_decoder.layers.N tensors")
    if layer_ids != set(range(len(layer_ids))):
        raise ValueError(f"decoder layer indices are not contiguous from 0: {sorted(layer_ids)}")

    obs_encoding_size = _require(state_dict, "compress_obs_enc.weight").shape[0]
    pos_enc = _require(state_dict, "decoder.positional_encoding.pos_enc")
    if pos_enc.ndim != 3 or pos_enc.shape[0] != 1 or pos_enc.shape[2] != obs_encoding_size:
        raise ValueError(
            f"decoder.positional_encoding.pos_enc has shape {list(pos_enc.shape)}, "
            f"expected (1, context_size + 2, {obs_encoding_size})"
        )
    ff_width = _require(state_dict, "decoder.sa_decoder.layers.0.linear1.weight").shape[0]
    action_rows = _require(state_dict, "action_predictor.0.weight").shape[0]
    if action_rows % NUM_ACTION_PARAMS:
        raise ValueError(
            f"action_predictor.0.weight has {action_rows} rows, not a multiple of "
            f"{NUM_ACTION_PARAMS} (x, y, cos, sin): was the model trained with learn_angle=False?"
        )
    # EfficientNet-B0's stem (ViNT's), or that of one of the lighter options
    stem = next((k for k in GOAL_STEM_KEYS if k in state_dict), GOAL_STEM_KEYS[0])
    goal_in_channels = _require(state_dict, stem).shape[1]
    return {
        "mha_num_attention_layers": len(layer_ids),
        "obs_encoding_size": obs_encoding_size,
        "context_size": pos_enc.shape[1] - 2,  # ctx+1 observation tokens and 1 goal token
        "mha_ff_dim_factor": ff_width // obs_encoding_size,
        "len_traj_pred": action_rows // NUM_ACTION_PARAMS,
        "goal_encoder_in_channels": goal_in_channels,
        "late_fusion": goal_in_channels == 3,
    }
