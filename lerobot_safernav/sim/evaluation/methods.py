"""The methods the closed-loop benchmark compares: labels, plot styles, the checkpoint each runs.

A row of the benchmark is a :class:`MethodSpec`; ``safernav-sim benchmark --methods`` takes the keys of
:data:`METHODS`: every registered policy's rows (``policies/registry.py``) and the scripted ones. ``benchmark`` runs them, ``benchmark_report`` writes their tables and plots.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_safernav.policies.registry import POLICIES, BenchmarkRole

ROBOT_LABELS = {"robomaster": "RoboMaster", "turtlebot4": "TurtleBot4", "locobot": "LoCoBot"}
SCENARIO_LABELS = {"corner_appear": "(i) Corner-appear", "front_approach": "(ii) Front-approach"}


@dataclass(frozen=True)
class MethodSpec:
    label: str
    checkpoint: str | None  # which checkpoint it runs (None: scripted)
    care: bool = False
    color: str = "k"
    marker: str = "o"
    segmented: bool = False  # masks from BenchmarkSettings.segmenter instead of the exact ones
    camera_depth: bool = False  # CARE's depth from BenchmarkSettings.depth instead of the exact one


def _policy_methods() -> dict[str, MethodSpec]:
    """Every registered policy's benchmark rows (``policies.registry``), in registration order."""
    return {
        method.key: MethodSpec(
            method.label,
            role.name,
            care=method.care,
            color=method.color,
            marker=method.marker,
            segmented=method.segmented,
            camera_depth=method.camera_depth,
        )
        for spec in POLICIES.values()
        for role in spec.roles
        for method in role.methods
    }


# Rows without a checkpoint (scripted, privileged drivers).
SCRIPTED_METHODS: dict[str, MethodSpec] = {
    "oracle": MethodSpec("Oracle planner (privileged)", None, color="k", marker="P"),
    "route": MethodSpec("Route follower (privileged, blind)", None, color="tab:brown", marker="X"),
}
METHODS: dict[str, MethodSpec] = {**_policy_methods(), **SCRIPTED_METHODS}
# The checkpoint roles: role -> its registry entry (``safernav-sim benchmark --<role>``).
ROLES: dict[str, BenchmarkRole] = {role.name: role for spec in POLICIES.values() for role in spec.roles}
# The config switches each checkpoint role must have (paper §5.4 ablation).
ABLATION_SWITCHES = {name: dict(role.switches) for name, role in ROLES.items() if role.switches}
CHECKPOINT_TYPES = {role.name: spec.type for spec in POLICIES.values() for role in spec.roles}
