"""The policy registry: one :class:`PolicySpec` per policy type, read by everything that lists the
policies (the simulator benchmark's methods and its ``safernav-sim benchmark`` flags, the
``safernav-import-vint --as`` choices, the base policy's initial checkpoint, the contract test).

A policy type is its folder (``policies/<type>/``: ``configuration_<type>``, ``modeling_<type>``,
``processor_<type>``) plus one :func:`register_policy` call, here or in the module that defines
the type (README, "Adding a policy").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from lerobot.configs.policies import PreTrainedConfig

from lerobot_safernav.policies.gnm.configuration_gnm import GNMConfig
from lerobot_safernav.policies.nomad.configuration_nomad import NoMaDConfig
from lerobot_safernav.policies.safernav.configuration_safernav import SaferNavConfig
from lerobot_safernav.policies.vint.configuration_vint import ViNTConfig


@dataclass(frozen=True)
class BenchmarkMethod:
    """A row of the closed-loop benchmark (``safernav-sim benchmark --methods <key>``); its plot style is
    the benchmark's (``sim/evaluation/methods.PLOT_STYLES``)."""

    key: str
    label: str
    care: bool = False
    """Driven through CARE (``sim/evaluation/care.py``) instead of the policy's first waypoint path."""
    segmented: bool = False
    """On masks of ``--segmenter`` instead of the simulator's exact ones."""
    camera_depth: bool = False
    """CARE on the depth of ``--depth`` (a network's estimate from the frame) instead of the exact one."""


def baseline_methods(key: str, label: str) -> tuple[BenchmarkMethod, ...]:
    """A baseline's rows: the policy alone, through CARE, and through CARE on the ``--depth`` network's
    camera depth (``<key>``, ``<key>+care``, ``<key>+care-camera``)."""
    return (
        BenchmarkMethod(key, label),
        BenchmarkMethod(f"{key}+care", f"{label} + CARE", care=True),
        BenchmarkMethod(f"{key}+care-camera", f"{label} + CARE, camera depth", care=True, camera_depth=True),
    )


@dataclass(frozen=True)
class BenchmarkRole:
    """A checkpoint the benchmark takes (``safernav-sim benchmark <flag> PATH``) and the methods it runs."""

    name: str
    """The role's key (the ``checkpoints`` dict of ``run_benchmark``, the flag's argparse dest)."""
    flag: str
    help: str
    methods: tuple[BenchmarkMethod, ...]
    switches: Mapping[str, Any] = field(default_factory=dict)
    """Config values a checkpoint of this role must have (the ablations' switches)."""


@dataclass(frozen=True)
class PolicySpec:
    """What the package's tools need to know of a policy type."""

    type: str
    """The ``--policy.type`` name, as the config class is registered with LeRobot."""
    config_class: type
    initial_checkpoint_field: str
    """The config field that names the weights a new policy starts from (``--policy.<field>=``); the
    base policy reads it and calls ``load_initial_checkpoint``."""
    roles: tuple[BenchmarkRole, ...] = ()
    vint_backbone: bool = False
    """Its saved weights hold ViNT's backbone (``model.backbone.*``): a source for the ViNT import."""


POLICIES: dict[str, PolicySpec] = {}


def register_policy(spec: PolicySpec) -> PolicySpec:
    """Add ``spec`` to :data:`POLICIES` after checking it against LeRobot's registration and the
    other entries (one config class per type, an existing checkpoint field, unique roles and methods)."""
    registered = PreTrainedConfig.get_known_choices().get(spec.type)
    if registered is not spec.config_class:
        raise ValueError(
            f"policy type '{spec.type}': {spec.config_class.__name__} is not the config class LeRobot has "
            f"registered under that name ({getattr(registered, '__name__', None)}); decorate it with "
            f"@PreTrainedConfig.register_subclass('{spec.type}')"
        )
    if spec.initial_checkpoint_field not in {f.name for f in dataclasses.fields(spec.config_class)}:
        raise ValueError(
            f"policy type '{spec.type}': {spec.config_class.__name__} has no field '{spec.initial_checkpoint_field}'"
        )
    others = [s for t, s in POLICIES.items() if t != spec.type]
    taken_roles = {r.name for s in others for r in s.roles}
    taken_methods = {m.key for s in others for r in s.roles for m in r.methods}
    for role in spec.roles:
        if role.name in taken_roles:
            raise ValueError(f"policy type '{spec.type}': benchmark role '{role.name}' is taken")
        clash = {m.key for m in role.methods} & taken_methods
        if clash:
            raise ValueError(f"policy type '{spec.type}': benchmark methods {sorted(clash)} are taken")
    POLICIES[spec.type] = spec
    # the config reads its own initial checkpoint while it is built, without importing this module
    spec.config_class.initial_checkpoint_field = spec.initial_checkpoint_field
    return spec


def policy_spec(policy_type: str) -> PolicySpec:
    """The registry entry of ``policy_type`` (``KeyError`` naming the known types)."""
    try:
        return POLICIES[policy_type]
    except KeyError:
        raise KeyError(f"policy type '{policy_type}' is not registered; known: {sorted(POLICIES)}") from None


register_policy(
    PolicySpec(
        "safernav",
        SaferNavConfig,
        "vint_checkpoint",
        vint_backbone=True,
        roles=(
            BenchmarkRole(
                "safernav",
                "--safernav",
                "safernav checkpoint: row SAFER-Nav",
                (
                    BenchmarkMethod("safernav", "SAFER-Nav"),
                    BenchmarkMethod("safernav-segmenter", "SAFER-Nav, segmenter masks", segmented=True),
                ),
                switches={"use_direct_path": True, "use_seg_only_branch": True},
            ),
            BenchmarkRole(
                "safernav_direct",
                "--safernav-direct-only",
                "ablation checkpoint trained with use_seg_only_branch=false",
                (BenchmarkMethod("safernav-direct", "SAFER-Nav, direct path only"),),
                switches={"use_direct_path": True, "use_seg_only_branch": False},
            ),
            BenchmarkRole(
                "safernav_seg",
                "--safernav-seg-only",
                "ablation checkpoint trained with use_direct_path=false",
                (BenchmarkMethod("safernav-seg", "SAFER-Nav, seg-only branch only"),),
                switches={"use_direct_path": False, "use_seg_only_branch": True},
            ),
        ),
    )
)
register_policy(
    PolicySpec(
        "vint",
        ViNTConfig,
        "vint_checkpoint",
        vint_backbone=True,
        roles=(
            BenchmarkRole(
                "vint",
                "--vint",
                "vint checkpoint (pretrained_model folder or Hub id): rows ViNT and ViNT + CARE (with --depth: + camera depth)",
                baseline_methods("vint", "ViNT"),
            ),
        ),
    )
)
register_policy(
    PolicySpec(
        "nomad",
        NoMaDConfig,
        "nomad_checkpoint",
        roles=(
            BenchmarkRole(
                "nomad",
                "--nomad",
                "nomad checkpoint: rows NoMaD and NoMaD + CARE (with --depth: + camera depth)",
                baseline_methods("nomad", "NoMaD"),
            ),
        ),
    )
)
register_policy(
    PolicySpec(
        "gnm",
        GNMConfig,
        "gnm_checkpoint",
        roles=(
            BenchmarkRole(
                "gnm",
                "--gnm",
                "gnm checkpoint: rows GNM and GNM + CARE (with --depth: + camera depth)",
                baseline_methods("gnm", "GNM"),
            ),
        ),
    )
)
