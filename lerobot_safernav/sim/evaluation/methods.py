"""The methods the closed-loop benchmark compares: labels, plot styles, the checkpoint each runs.

A row of the benchmark is a :class:`MethodSpec`; ``safernav-sim benchmark --methods`` takes the keys of
:data:`METHODS`: every registered policy's rows (``policies/registry.py``) and the scripted ones, each
plotted in its :data:`PLOT_STYLES` entry. ``benchmark`` runs them, ``benchmark_report`` writes their
tables and plots.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_safernav.policies.registry import POLICIES, BenchmarkRole

ROBOT_LABELS = {"robomaster": "RoboMaster", "turtlebot4": "TurtleBot4", "locobot": "LoCoBot"}
SCENARIO_LABELS = {"corner_appear": "(i) Corner-appear", "front_approach": "(ii) Front-approach"}


# Matplotlib colour and marker of each row, by method key; a row of a policy registered without one
# here plots in DEFAULT_STYLE.
PLOT_STYLES: dict[str, tuple[str, str]] = {
    "safernav": ("tab:blue", "*"),
    "safernav-segmenter": ("tab:cyan", "p"),
    "safernav-direct": ("tab:purple", "v"),
    "safernav-seg": ("tab:orange", "^"),
    "vint": ("tab:red", "s"),
    "vint+care": ("teal", "D"),
    "vint+care-camera": ("navy", "d"),
    "nomad": ("tab:green", "o"),
    "nomad+care": ("olive", "h"),
    "nomad+care-camera": ("goldenrod", "H"),
    "gnm": ("tab:gray", "d"),
    "gnm+care": ("tab:pink", "8"),
    "gnm+care-camera": ("darkmagenta", "<"),
    "oracle": ("k", "P"),
    "route": ("tab:brown", "X"),
}
DEFAULT_STYLE = ("k", "o")


@dataclass(frozen=True)
class MethodSpec:
    label: str
    checkpoint: str | None  # which checkpoint it runs (None: scripted)
    care: bool = False
    color: str = DEFAULT_STYLE[0]
    marker: str = DEFAULT_STYLE[1]
    segmented: bool = False  # masks from BenchmarkSettings.segmenter instead of the exact ones
    camera_depth: bool = False  # CARE's depth from BenchmarkSettings.depth instead of the exact one


def _policy_methods() -> dict[str, MethodSpec]:
    """Every registered policy's benchmark rows (``policies.registry``), in registration order."""
    methods = {}
    for spec in POLICIES.values():
        for role in spec.roles:
            for method in role.methods:
                color, marker = PLOT_STYLES.get(method.key, DEFAULT_STYLE)
                methods[method.key] = MethodSpec(
                    method.label,
                    role.name,
                    care=method.care,
                    color=color,
                    marker=marker,
                    segmented=method.segmented,
                    camera_depth=method.camera_depth,
                )
    return methods


# Rows without a checkpoint (scripted, privileged drivers).
SCRIPTED_METHODS: dict[str, MethodSpec] = {
    key: MethodSpec(label, None, color=PLOT_STYLES[key][0], marker=PLOT_STYLES[key][1])
    for key, label in (
        ("oracle", "Oracle planner (privileged)"),
        ("route", "Route follower (privileged, blind)"),
    )
}
METHODS: dict[str, MethodSpec] = {**_policy_methods(), **SCRIPTED_METHODS}
# The checkpoint roles: role -> its registry entry (``safernav-sim benchmark --<role>``).
ROLES: dict[str, BenchmarkRole] = {role.name: role for spec in POLICIES.values() for role in spec.roles}
# The config switches each checkpoint role must have (paper §5.4 ablation).
ABLATION_SWITCHES = {name: dict(role.switches) for name, role in ROLES.items() if role.switches}
CHECKPOINT_TYPES = {role.name: spec.type for spec in POLICIES.values() for role in spec.roles}
