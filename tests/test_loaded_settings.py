"""Fine-tunes read their settings from what they load (issue 41): the training dataset's frame rate and
metres per step, the initial checkpoint's image encoder, context size and image size. A value the user
gives that differs is refused in one line naming both values and the flag; the saved config holds the
values resolved, so loading it needs nothing else."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.policies.factory import get_policy_class, make_policy

from lerobot_safernav import schema
from lerobot_safernav.checkpoints.vint_checkpoint import save_state_dict_safetensors
from lerobot_safernav.checkpoints.vint_import import vint_names_from_policy_state

# What the tiny source checkpoints are built with: none of it is a default of any policy type.
RECORDED = {"image_encoder": "conv4", "context_size": 2, "image_height": 72, "image_width": 96}
# A given value that differs from RECORDED, per field.
CONFLICTING = {
    "image_encoder": "mobilenet-v3-small",
    "context_size": 5,
    "image_height": 64,
    "image_width": 85,
}

# (policy type, its initial-checkpoint field, the source's policy type, other settings)
STARTS = [
    ("gnm", "gnm_checkpoint", "gnm", {}),
    ("safernav", "vint_checkpoint", "gnm", {"backbone": "gnm"}),
    ("vint", "vint_checkpoint", "vint", {}),
    ("safernav", "vint_checkpoint", "vint", {}),
    ("nomad", "nomad_checkpoint", "nomad", {}),
]
START_IDS = ["gnm", "safernav-on-gnm", "vint", "safernav-on-vint", "nomad"]


def config_of(kind: str, **settings):
    inputs, outputs = schema.policy_features(with_mask=kind == "safernav")
    extra = (
        {"allow_random_backbone": True} if kind == "safernav" and "vint_checkpoint" not in settings else {}
    )
    return get_policy_class(kind).config_class(
        device="cpu", input_features=inputs, output_features=outputs, **extra, **settings
    )


def build(kind: str, dataset_meta=None, **settings):
    torch.manual_seed(0)
    config = config_of(kind, **settings)
    if dataset_meta is not None:  # as lerobot-train builds it
        return make_policy(config, ds_meta=dataset_meta)
    return get_policy_class(kind)(config)


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """Random-init gnm, vint and nomad policy folders built with ``RECORDED``."""
    root = tmp_path_factory.mktemp("sources")
    for kind in ("gnm", "vint", "nomad"):
        build(kind, **RECORDED).save_pretrained(root / kind)
    return root


@pytest.fixture(scope="module")
def one_hz(tmp_path_factory):
    """The metadata of an (empty) dataset at 1 Hz and 0.2 m per step, as ``safernav-sim generate
    --frame-stride 4`` writes one."""
    root = tmp_path_factory.mktemp("one_hz") / "dataset"
    dataset = schema.create_dataset(
        "local/one_hz",
        root,
        fps=1,
        metric_waypoint_spacing=0.2,
        mask_source=schema.mask_source_record("simulator"),
    )
    return dataset.meta


@pytest.mark.parametrize("kind", ["gnm", "vint", "nomad", "safernav"])
def test_fps_and_spacing_not_given_are_the_datasets_and_are_saved(kind, one_hz, tmp_path):
    policy = build(kind, one_hz, image_encoder="conv4")
    assert (policy.config.fps, policy.config.metric_waypoint_spacing) == (1.0, 0.2)
    policy.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert (saved["fps"], saved["metric_waypoint_spacing"]) == (1.0, 0.2)
    reloaded = get_policy_class(kind).from_pretrained(tmp_path)
    assert (reloaded.config.fps, reloaded.config.metric_waypoint_spacing) == (1.0, 0.2)


def test_fps_and_spacing_given_equal_to_the_datasets_are_accepted(one_hz):
    config = build("gnm", one_hz, image_encoder="conv4", fps=1, metric_waypoint_spacing=0.2).config
    assert (config.fps, config.metric_waypoint_spacing) == (1.0, 0.2)


@pytest.mark.parametrize(
    "given, message",
    [
        (
            {"fps": 4},
            "dataset 'local/one_hz' records fps=1.0 but --policy.fps=4 was given; leave --policy.fps out "
            "to take the dataset's (goal offsets and context spacing are counted in frames)",
        ),
        (
            {"metric_waypoint_spacing": 0.255},
            "dataset 'local/one_hz' records metric_waypoint_spacing=0.2 but "
            "--policy.metric_waypoint_spacing=0.255 was given; leave --policy.metric_waypoint_spacing out "
            "to take the dataset's",
        ),
    ],
    ids=["fps", "metric_waypoint_spacing"],
)
def test_a_given_fps_or_spacing_that_differs_from_the_datasets_is_refused(one_hz, given, message):
    with pytest.raises(ValueError) as error:
        build("gnm", one_hz, image_encoder="conv4", **given)
    assert str(error.value) == message


def test_nothing_given_and_nothing_loaded_keeps_each_types_defaults():
    gnm, nomad, vint = config_of("gnm"), config_of("nomad"), config_of("vint")
    assert (gnm.image_encoder, gnm.context_size, gnm.fps, gnm.metric_waypoint_spacing) == (
        "mobilenet-v2",
        5,
        4.0,
        0.255,
    )
    assert (nomad.image_encoder, nomad.context_size, nomad.image_height, nomad.image_width) == (
        "efficientnet-b0",
        3,
        96,
        96,
    )
    assert (vint.image_encoder, vint.context_size, vint.image_height, vint.image_width) == (
        "efficientnet-b0",
        5,
        64,
        85,
    )


@pytest.mark.parametrize("kind, field, source_kind, settings", STARTS, ids=START_IDS)
def test_encoder_context_and_image_size_not_given_are_the_initial_checkpoints(
    kind, field, source_kind, settings, sources, tmp_path
):
    source = sources / source_kind
    policy = build(kind, **settings, **{field: str(source)})
    assert {name: getattr(policy.config, name) for name in RECORDED} == RECORDED
    assert getattr(policy.config, field) is None and str(source) in policy.config.initialized_from
    policy.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert {name: saved[name] for name in RECORDED} == RECORDED and saved[field] is None
    reloaded = get_policy_class(kind).from_pretrained(tmp_path)
    assert {name: getattr(reloaded.config, name) for name in RECORDED} == RECORDED


@pytest.mark.parametrize("name", sorted(CONFLICTING))
@pytest.mark.parametrize("kind, field, source_kind, settings", STARTS, ids=START_IDS)
def test_a_given_setting_that_differs_from_the_initial_checkpoints_is_refused(
    kind, field, source_kind, settings, name, sources
):
    source = sources / source_kind
    with pytest.raises(ValueError) as error:
        build(kind, **settings, **{field: str(source), name: CONFLICTING[name]})
    assert str(error.value) == (
        f"--policy.{field}={source} records {name}={RECORDED[name]} but --policy.{name}={CONFLICTING[name]} "
        f"was given; leave --policy.{name} out to take the checkpoint's"
    )


@pytest.mark.parametrize("name", sorted(RECORDED))
def test_a_given_setting_equal_to_the_initial_checkpoints_is_accepted(name, sources):
    config = config_of("gnm", gnm_checkpoint=str(sources / "gnm"), **{name: RECORDED[name]})
    assert {n: getattr(config, n) for n in RECORDED} == RECORDED


def test_a_vint_file_of_tensors_gives_the_context_size_of_its_positional_encoding(tmp_path):
    state = build("vint", context_size=2).state_dict()
    file = tmp_path / "vint_context2.safetensors"
    save_state_dict_safetensors(vint_names_from_policy_state(state), file)  # as --as safetensors writes
    config = config_of("safernav", vint_checkpoint=str(file))
    assert (config.context_size, config.image_encoder) == (2, "efficientnet-b0")
    with pytest.raises(ValueError) as error:
        build("vint", vint_checkpoint=str(file), context_size=5)
    assert str(error.value) == (
        f"--policy.vint_checkpoint={file} records context_size=2 but --policy.context_size=5 was given; "
        "leave --policy.context_size out to take the checkpoint's"
    )


@pytest.mark.slow  # launches lerobot-train
def test_lerobot_train_refuses_a_conflict_with_the_checkpoint_in_one_line(sources, sim_dataset, tmp_path):
    """Through draccus' parsing (which would replace an error raised while it builds the config by
    "Couldn't instantiate class"), the refusal reaches the user as the one line that names both values."""
    result = subprocess.run(
        [
            str(Path(sys.executable).parent / "lerobot-train"),
            "--policy.type=gnm",
            f"--policy.gnm_checkpoint={sources / 'gnm'}",
            "--policy.context_size=5",
            "--dataset.repo_id=local/safernav_test",
            f"--dataset.root={sim_dataset}",
            "--steps=1",
            "--batch_size=2",
            "--num_workers=0",
            "--policy.device=cpu",
            f"--output_dir={tmp_path / 'out'}",
        ],
        cwd=tmp_path,
        env={**os.environ, "HF_HUB_OFFLINE": "1"},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode != 0
    assert (
        f"ValueError: --policy.gnm_checkpoint={sources / 'gnm'} records context_size=2 but "
        "--policy.context_size=5 was given; leave --policy.context_size out to take the checkpoint's"
    ) in result.stderr
    assert not (tmp_path / "out" / "checkpoints").exists()


def test_a_fine_tune_is_driven_as_its_initial_checkpoint_unless_told_otherwise(tmp_path):
    """waypoint_index, localization_radius, close_threshold and inference_rate_hz carry over from the
    initial checkpoint (SAFER-Nav on a backbone tuned for waypoint 1 is driven at waypoint 1); a given
    value is a choice, not a conflict; without a checkpoint, navigate.py's defaults."""
    tuned = dict(RECORDED, waypoint_index=1, close_threshold=2.0, inference_rate_hz=8.0)
    build("gnm", **tuned).save_pretrained(tmp_path / "gnm")
    source = {"backbone": "gnm", "vint_checkpoint": str(tmp_path / "gnm")}
    config = config_of("safernav", **source)
    assert (config.waypoint_index, config.localization_radius, config.close_threshold) == (1, 4, 2.0)
    assert config.inference_rate_hz == 8.0
    config = config_of("safernav", waypoint_index=3, inference_rate_hz=4.0, **source)
    assert (config.waypoint_index, config.inference_rate_hz, config.close_threshold) == (3, 4.0, 2.0)
    config = config_of("gnm")
    assert (config.waypoint_index, config.localization_radius, config.close_threshold) == (2, 4, 3.0)
    assert config.inference_rate_hz is None
