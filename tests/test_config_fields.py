"""Each policy type's config saves the network settings it uses and no other (ViNT's transformer fields
only ``vint`` and ``safernav``, the BatchNorm momentum only the types with BatchNorms), and a config.json
an older version wrote, with the fields it never used, still loads: they are dropped with one notice."""

import json
import logging
from dataclasses import fields
from pathlib import Path

import draccus
import pytest
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class

from lerobot_safernav import schema
from lerobot_safernav.policies.configuration_navigation import load_policy_config
from lerobot_safernav.policies.registry import POLICIES

ROOT = Path(__file__).resolve().parents[1]
# The policy section of the committed GNM's training record, as the config of its version saved it
# (its config.json has since been rewritten without the fields GNM never used, so lerobot-eval loads it)
COMMITTED_GNM = ROOT / "results/sim_study/backbone_episode_ends/pretrained_model_003500/train_config.json"
VINT_TRANSFORMER = {
    "mha_num_attention_heads",
    "mha_num_attention_layers",
    "mha_ff_dim_factor",
    "mha_dropout",
    "decoder_output_layers",
}


def make(kind: str, **overrides):
    size = (96, 96) if kind == "nomad" else schema.DEFAULT_IMAGE_SIZE
    inputs, outputs = schema.policy_features(*size, with_mask=kind == "safernav")
    extra = {"allow_random_backbone": True} if kind == "safernav" else {}
    policy_cls = get_policy_class(kind)
    torch.manual_seed(0)
    config = policy_cls.config_class(
        device="cpu", input_features=inputs, output_features=outputs, **extra, **overrides
    )
    return policy_cls(config)


def saved_keys(kind: str, tmp_path: Path, **overrides) -> set[str]:
    make(kind, **overrides).save_pretrained(tmp_path / kind)
    return set(json.loads((tmp_path / kind / "config.json").read_text()))


def test_each_type_saves_only_the_network_settings_it_uses(tmp_path):
    gnm = saved_keys("gnm", tmp_path, image_encoder="conv4")
    nomad = saved_keys("nomad", tmp_path, image_encoder="conv4")
    vint = saved_keys("vint", tmp_path, image_encoder="conv4")
    assert not gnm & VINT_TRANSFORMER and "batch_norm_momentum" in gnm
    assert nomad & VINT_TRANSFORMER == VINT_TRANSFORMER - {"decoder_output_layers"}  # its own transformer
    assert "batch_norm_momentum" not in nomad  # GroupNorm encoders
    assert VINT_TRANSFORMER | {"batch_norm_momentum"} <= vint
    assert VINT_TRANSFORMER | {"batch_norm_momentum"} <= {
        f.name for f in fields(POLICIES["safernav"].config_class)
    }


def test_the_obsolete_fields_are_what_the_committed_gnm_saved_beyond_the_current_fields():
    committed = json.loads(COMMITTED_GNM.read_text())["policy"]  # the config only, not its weights
    current = {f.name for f in fields(POLICIES["gnm"].config_class)} | {"type"}
    assert set(committed) - current == set(POLICIES["gnm"].config_class.obsolete_fields) == VINT_TRANSFORMER


@pytest.mark.parametrize(
    ("kind", "obsolete"),
    [
        (
            "gnm",
            {
                k: v
                for k, v in json.loads(COMMITTED_GNM.read_text())["policy"].items()
                if k in VINT_TRANSFORMER
            },
        ),
        ("nomad", {"batch_norm_momentum": 0.01, "decoder_output_layers": [256, 128, 64, 32]}),
    ],
)
def test_an_old_config_with_fields_the_type_never_used_loads_with_one_notice(
    kind, obsolete, tmp_path, caplog
):
    policy = make(kind, image_encoder="conv4", context_size=3)
    folder = tmp_path / "old"
    policy.save_pretrained(folder)
    config_file = folder / "config.json"
    config_file.write_text(json.dumps({**json.loads(config_file.read_text()), **obsolete}))
    # LeRobot's own loader refuses keys the dataclass lacks: why the package drops them first
    with pytest.raises(draccus.utils.DecodingError, match="are not valid for"):
        PreTrainedConfig.from_pretrained(folder)

    with caplog.at_level(logging.WARNING):
        config = load_policy_config(folder)
    notices = [r.getMessage() for r in caplog.records if "ignoring" in r.getMessage()]
    dropped = ", ".join(k for k in type(config).obsolete_fields if k in obsolete)
    assert notices == [
        f"{config_file}: ignoring {dropped}, saved by an older '{kind}' config that never used them"
    ]
    assert type(config) is POLICIES[kind].config_class
    assert (config.context_size, config.image_encoder) == (3, "conv4")
    assert type(config).from_pretrained(folder).context_size == 3  # the class's loader is the same

    loaded = type(policy).from_pretrained(folder)
    assert loaded.config.context_size == 3
    for name, tensor in policy.state_dict().items():
        assert torch.equal(loaded.state_dict()[name], tensor), name
    loaded.save_pretrained(tmp_path / "resaved")
    assert not set(obsolete) & set(json.loads((tmp_path / "resaved" / "config.json").read_text()))


def test_an_unknown_field_that_is_not_obsolete_is_still_refused(tmp_path):
    folder = tmp_path / "typo"
    make("gnm", image_encoder="conv4").save_pretrained(folder)
    config_file = folder / "config.json"
    config_file.write_text(json.dumps({**json.loads(config_file.read_text()), "contexts_per_windw": 2}))
    with pytest.raises(draccus.utils.DecodingError, match="`contexts_per_windw` are not valid for"):
        load_policy_config(folder)


def test_import_as_gnm_writes_a_gnm_folder_without_the_transformer_setting(tmp_path):
    from lerobot_safernav.checkpoints.import_command import main as import_main

    source = make("gnm")
    source.save_pretrained(tmp_path / "source")
    import_main([str(tmp_path / "source"), str(tmp_path / "imported"), "--as", "gnm"])
    saved = json.loads((tmp_path / "imported" / "config.json").read_text())
    assert saved["type"] == "gnm" and not set(saved) & VINT_TRANSFORMER
    imported = get_policy_class("gnm").from_pretrained(tmp_path / "imported")
    for name, tensor in source.model.state_dict().items():
        assert torch.equal(imported.model.state_dict()[name], tensor), name
