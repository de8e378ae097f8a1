"""Loading ViNT checkpoints without ViNT's code, and matching their tensors to a model."""

from __future__ import annotations

import importlib.abc
import logging
import re
import sys
import types
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from vint_standin import (
    RELEASED_NUM_TENSORS,
    STANDIN_MODULE_NAMES,
    standin_modules_registered,
    write_released_format_checkpoint,
)

from lerobot_safernav.checkpoints.vint_checkpoint import (
    KNOWN_UNUSED_VINT_KEYS,
    CheckpointMismatchError,
    StubModule,
    StubObject,
    infer_vint_architecture,
    load_vint_state_dict,
    match_state_dict,
    matches_any,
    save_state_dict_safetensors,
    stubbing_pickle_module,
)

FOREIGN_TOP_LEVEL = ("vint_train", "efficientnet_pytorch", "warmup_scheduler", "diffusion_policy")
HEAD_PATTERNS = ("dist_predictor.*", "action_predictor.*")
SA_LAYER_TENSORS = 12  # in_proj w/b, out_proj w/b, linear1 w/b, linear2 w/b, norm1 w/b, norm2 w/b
FC_TENSORS = 4  # obs_encoder._fc.{weight,bias}, goal_encoder._fc.{weight,bias}
TENSORS_PER_DECODER_LAYER = 12


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def released(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, object]]:
    """Released-format files (plain and DataParallel-wrapped, 4 layers; plain, 2 layers)."""
    folder = tmp_path_factory.mktemp("vint")
    paths = {name: folder / f"{name}.pth" for name in ("plain", "data_parallel", "two_layers")}
    originals = {
        "plain": write_released_format_checkpoint(paths["plain"]),
        "data_parallel": write_released_format_checkpoint(paths["data_parallel"], data_parallel=True),
        "two_layers": write_released_format_checkpoint(paths["two_layers"], num_layers=2),
    }
    yield {"paths": paths, "originals": originals}
    for path in paths.values():
        path.unlink(missing_ok=True)  # ~120 MB each


class _RefuseForeignImports(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: object, target: object = None) -> None:
        if fullname.split(".")[0] in FOREIGN_TOP_LEVEL:
            raise ImportError(f"{fullname} is deliberately unimportable in this test")
        return None


@pytest.fixture
def foreign_packages_unimportable(monkeypatch: pytest.MonkeyPatch) -> None:
    """As on a machine without ViNT's training code (efficientnet_pytorch is hidden too)."""
    for name in list(sys.modules):
        if name.split(".")[0] in FOREIGN_TOP_LEVEL:
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(sys, "meta_path", [_RefuseForeignImports(), *sys.meta_path])


def shapes_without(state_dict: dict[str, torch.Tensor], patterns: Iterable[str]) -> dict[str, torch.Size]:
    patterns = tuple(patterns)
    return {k: v.shape for k, v in state_dict.items() if not matches_any(k, patterns)}


def assert_bit_identical(actual: dict[str, torch.Tensor], expected: dict[str, torch.Tensor]) -> None:
    assert sorted(actual) == sorted(expected)
    different = [
        k for k in expected if actual[k].dtype != expected[k].dtype or not torch.equal(actual[k], expected[k])
    ]
    assert different == []


# --------------------------------------------------------------------------- released format


def test_standins_are_gone_after_writing(released: dict[str, object]) -> None:
    for name in STANDIN_MODULE_NAMES:
        module = sys.modules.get(name)
        # Either absent, or the real installed efficientnet_pytorch put back (it has a file).
        assert module is None or getattr(module, "__file__", None) is not None, name


@pytest.mark.parametrize("variant", ["plain", "data_parallel"])
def test_released_format_loads_without_vint_code(
    released: dict[str, object], variant: str, foreign_packages_unimportable: None
) -> None:
    with pytest.raises(ImportError):
        __import__("efficientnet_pytorch")

    state_dict = load_vint_state_dict(released["paths"][variant])

    assert len(state_dict) == RELEASED_NUM_TENSORS == 799
    assert not any(k.startswith("module.") for k in state_dict)
    assert_bit_identical(state_dict, released["originals"][variant])
    assert (
        sum(
            v.numel()
            for k, v in state_dict.items()
            if not k.endswith(("running_mean", "running_var", "num_batches_tracked", "pos_enc"))
        )
        == 29_662_397
    )


def test_released_format_other_entries_become_stubs(
    released: dict[str, object], foreign_packages_unimportable: None
) -> None:
    checkpoint = torch.load(
        released["paths"]["data_parallel"],
        map_location="cpu",
        weights_only=False,
        pickle_module=stubbing_pickle_module(),
    )

    assert sorted(checkpoint) == ["avg_total_test_loss", "epoch", "model", "optimizer", "scheduler"]
    assert checkpoint["epoch"] == 3
    assert checkpoint["avg_total_test_loss"] == np.float64(1.5)
    vint = checkpoint["model"].module  # real nn.DataParallel around the stub
    assert isinstance(vint, StubModule) and type(vint).__name__ == "ViNT"
    assert type(vint.goal_encoder).__name__ == "EfficientNet"
    assert vint.goal_encoder._global_params._pickled_args[2] == 224  # GlobalParams.image_size
    scheduler = checkpoint["scheduler"]
    assert isinstance(scheduler, StubObject) and type(scheduler).__name__ == "GradualWarmupScheduler"
    assert (scheduler.total_epoch, scheduler.multiplier) == (4, 1)
    assert type(scheduler.after_scheduler).__name__ == "CosineAnnealingLR"
    assert isinstance(checkpoint["optimizer"], StubObject)
    assert checkpoint["optimizer"].param_groups[0]["lr"] == 5e-4


def test_refuses_to_unpickle_when_pickle_not_allowed(released: dict[str, object]) -> None:
    path = released["paths"]["plain"]
    with pytest.raises(ValueError, match=re.escape(str(path))) as error:
        load_vint_state_dict(path, allow_pickle=False)
    assert "safetensors" in str(error.value)


# --------------------------------------------------------------------------- plain formats


def small_state_dict() -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    return {
        "compress_obs_enc.weight": torch.randn(8, 4, generator=gen),
        "compress_obs_enc.bias": torch.randn(8, generator=gen),
        "obs_encoder._bn0.num_batches_tracked": torch.tensor(7),
        "decoder.positional_encoding.pos_enc": torch.randn(1, 7, 8, generator=gen, dtype=torch.float64),
    }


@pytest.mark.parametrize(
    "wrap",
    [
        pytest.param(lambda sd: sd, id="bare"),
        pytest.param(lambda sd: {"state_dict": sd, "epoch": 2}, id="state_dict_key"),
        pytest.param(lambda sd: {"model": sd, "epoch": 2}, id="model_key"),
        pytest.param(lambda sd: {f"module.{k}": v for k, v in sd.items()}, id="module_prefix"),
    ],
)
def test_plain_state_dict_pth_round_trip(tmp_path: Path, wrap) -> None:
    original = small_state_dict()
    path = tmp_path / "weights.pth"
    torch.save(wrap(original), path)

    assert_bit_identical(load_vint_state_dict(path, allow_pickle=False), original)


def test_safetensors_round_trip_of_released_checkpoint(released: dict[str, object], tmp_path: Path) -> None:
    """The one-time conversion: released vint.pth -> safetensors -> identical tensors."""
    converted = tmp_path / "vint.safetensors"
    save_state_dict_safetensors(load_vint_state_dict(released["paths"]["plain"]), converted)

    reloaded = load_vint_state_dict(converted)

    assert len(reloaded) == 799
    assert_bit_identical(reloaded, released["originals"]["plain"])
    converted.unlink()


def test_safetensors_accepts_views_and_shared_storage(tmp_path: Path) -> None:
    base = torch.arange(12, dtype=torch.float32).reshape(3, 4)
    state_dict = {"a": base, "a_transposed": base.t(), "a_row": base[1]}  # all one storage
    path = tmp_path / "shared.safetensors"

    save_state_dict_safetensors(state_dict, path)

    assert_bit_identical(load_vint_state_dict(path), {k: v.contiguous() for k, v in state_dict.items()})


def test_missing_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "nope" / "vint.pth"
    with pytest.raises(FileNotFoundError, match=re.escape(str(path))):
        load_vint_state_dict(path)


def test_unrecognized_structure_lists_top_level_keys(tmp_path: Path) -> None:
    path = tmp_path / "odd.pth"
    torch.save({"weights": [torch.zeros(2)], "step": 10}, path)

    with pytest.raises(ValueError) as error:
        load_vint_state_dict(path)

    message = str(error.value)
    assert str(path) in message
    assert "top-level keys ['weights', 'step']" in message


def test_not_a_checkpoint_is_named(tmp_path: Path) -> None:
    path = tmp_path / "notes.pth"
    path.write_bytes(b"this is not a torch file")

    with pytest.raises(ValueError, match=re.escape(str(path))):
        load_vint_state_dict(path)


# --------------------------------------------------------------------------- matching


def test_match_accounts_for_every_tensor(
    released: dict[str, object], caplog: pytest.LogCaptureFixture
) -> None:
    source = released["originals"]["plain"]
    expected = shapes_without(source, KNOWN_UNUSED_VINT_KEYS)
    sa_layer = sum(k.startswith("decoder.sa_layer.") for k in source)

    with caplog.at_level(logging.INFO, logger="lerobot_safernav.checkpoints.vint_checkpoint"):
        selected = match_state_dict(source, expected, source_name="vint.pth")

    skipped = len(source) - len(selected)
    assert sa_layer == SA_LAYER_TENSORS
    assert skipped == SA_LAYER_TENSORS + FC_TENSORS == 16
    assert len(selected) + skipped == len(source) == 799
    assert sorted(selected) == sorted(expected)
    assert all(selected[k] is source[k] for k in selected)
    assert "vint.pth: loading 783 tensors, skipped 16 known-unused tensors" in caplog.text


def test_match_backbone_without_heads(released: dict[str, object]) -> None:
    source = released["originals"]["plain"]
    skip = (*KNOWN_UNUSED_VINT_KEYS, *HEAD_PATTERNS)
    expected = shapes_without(source, skip)

    selected = match_state_dict(source, expected, skip_patterns=skip, source_name="vint.pth")

    assert len(selected) == 799 - 16 - 4 == 779
    assert not any(k.startswith(("dist_predictor.", "action_predictor.")) for k in selected)


def test_two_layer_checkpoint_names_every_missing_layer_tensor(released: dict[str, object]) -> None:
    four_layer_shapes = shapes_without(released["originals"]["plain"], KNOWN_UNUSED_VINT_KEYS)
    path = released["paths"]["two_layers"]
    source = load_vint_state_dict(path)

    with pytest.raises(CheckpointMismatchError) as error:
        match_state_dict(source, four_layer_shapes, source_name=str(path))

    missing = [
        k
        for k in four_layer_shapes
        if k.startswith(("decoder.sa_decoder.layers.2.", "decoder.sa_decoder.layers.3."))
    ]
    assert len(source) == 799 - 2 * TENSORS_PER_DECODER_LAYER
    assert error.value.missing == sorted(missing)
    assert len(error.value.missing) == 24
    assert (error.value.unexpected, error.value.mismatched) == ([], [])
    message = str(error.value)
    assert message.startswith(
        f"Checkpoint {path} does not match the model: 24 missing, 0 unexpected, 0 shape mismatches."
    )
    assert "  decoder.sa_decoder.layers.2.linear1.weight\n" in message
    assert all(f"  {k}" in message for k in missing)


def test_every_kind_of_mismatch_is_reported_together() -> None:
    expected = {"a.weight": torch.Size([4, 3]), "b.weight": torch.Size([2]), "c.bias": torch.Size([5])}
    source = {
        "a.weight": torch.zeros(4, 3),
        "b.weight": torch.zeros(3),  # wrong shape
        "z.extra": torch.zeros(1),  # unexpected
        "y.extra": torch.zeros(1),  # unexpected
        "obs_encoder._fc.bias": torch.zeros(1000),  # known unused: skipped, not an error
    }  # c.bias missing

    with pytest.raises(CheckpointMismatchError) as error:
        match_state_dict(source, expected, source_name="ckpt.pth")

    assert error.value.missing == ["c.bias"]
    assert error.value.unexpected == ["y.extra", "z.extra"]
    assert error.value.mismatched == [("b.weight", (3,), (2,))]
    assert str(error.value) == (
        "Checkpoint ckpt.pth does not match the model: 1 missing, 2 unexpected, 1 shape mismatches.\n"
        "Missing from the checkpoint (1):\n  c.bias\n"
        "Unexpected in the checkpoint (2):\n  y.extra\n  z.extra\n"
        "Shape mismatches (1):\n  b.weight: checkpoint [3] vs model [2]"
    )
    assert isinstance(error.value, ValueError)


def test_misshaped_released_tensor_names_both_shapes(released: dict[str, object]) -> None:
    source = dict(released["originals"]["plain"])
    expected = shapes_without(source, KNOWN_UNUSED_VINT_KEYS)
    source["compress_obs_enc.weight"] = torch.zeros(256, 1280)

    with pytest.raises(CheckpointMismatchError) as error:
        match_state_dict(source, expected, source_name="vint.pth")

    assert error.value.mismatched == [("compress_obs_enc.weight", (256, 1280), (512, 1280))]
    assert "compress_obs_enc.weight: checkpoint [256, 1280] vs model [512, 1280]" in str(error.value)


def test_expected_key_wins_over_skip_pattern() -> None:
    source = {"obs_encoder._fc.weight": torch.zeros(3, 2)}
    selected = match_state_dict(source, {"obs_encoder._fc.weight": torch.Size([3, 2])})
    assert list(selected) == ["obs_encoder._fc.weight"]


# --------------------------------------------------------------------------- architecture


def test_infer_released_architecture(released: dict[str, object]) -> None:
    assert infer_vint_architecture(released["originals"]["plain"]) == {
        "mha_num_attention_layers": 4,
        "obs_encoding_size": 512,
        "context_size": 5,
        "mha_ff_dim_factor": 4,
        "len_traj_pred": 5,
        "goal_encoder_in_channels": 6,
        "late_fusion": False,
    }
    assert infer_vint_architecture(released["originals"]["two_layers"])["mha_num_attention_layers"] == 2


def test_infer_rejects_unreadable_shapes(released: dict[str, object]) -> None:
    source = dict(released["originals"]["plain"])
    source["action_predictor.0.weight"] = torch.zeros(10, 32)  # 5 waypoints x (x, y): no angles
    with pytest.raises(ValueError, match="10 rows, not a multiple of 4"):
        infer_vint_architecture(source)

    del source["compress_obs_enc.weight"]
    with pytest.raises(ValueError, match="'compress_obs_enc.weight' is not in the checkpoint"):
        infer_vint_architecture(source)


# --------------------------------------------------------------------------- robustness


@pytest.mark.filterwarnings("ignore:Couldn't retrieve source code:UserWarning")
def test_legacy_serialization_format_loads(tmp_path: Path) -> None:
    """torch.save(..., _use_new_zipfile_serialization=False) goes through pickle_module.load too."""

    path = tmp_path / "legacy.pth"
    with standin_modules_registered() as classes:
        decoder = classes.MultiLayerDecoder(
            embed_dim=8, seq_len=3, output_layers=[4], nhead=2, num_layers=1, ff_dim_factor=2
        )
        original = {k: v.clone() for k, v in decoder.state_dict().items()}
        torch.save({"model": decoder, "epoch": 1}, path, _use_new_zipfile_serialization=False)

    state_dict = load_vint_state_dict(path)

    assert len(state_dict) == 1 + 12 + 12 + 2 * 2  # pos_enc, sa_layer, 1 decoder layer, 2 linears
    assert_bit_identical(state_dict, original)


def test_unanticipated_foreign_plain_object_does_not_break_loading(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    class TrainConfig:  # a vint_train class that is not an nn.Module
        def __init__(self) -> None:
            self.lr = 5e-4

    module = types.ModuleType("vint_train")
    TrainConfig.__module__, TrainConfig.__qualname__ = "vint_train", "TrainConfig"
    module.TrainConfig = TrainConfig
    model = torch.nn.Linear(2, 2)
    path = tmp_path / "with_config.pth"
    monkeypatch.setitem(sys.modules, "vint_train", module)
    torch.save({"model": model, "config": TrainConfig()}, path)
    monkeypatch.delitem(sys.modules, "vint_train")

    assert_bit_identical(load_vint_state_dict(path), dict(model.state_dict()))
    config = torch.load(path, weights_only=False, pickle_module=stubbing_pickle_module())["config"]
    assert config._pickled_state == {"lr": 5e-4}
