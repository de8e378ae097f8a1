"""The methods the closed-loop benchmark compares: labels, plot styles, the checkpoint each runs.

A row of the benchmark is a :class:`MethodSpec`; ``safernav-sim benchmark --methods`` takes the keys of
:data:`METHODS`. ``benchmark`` runs them, ``benchmark_report`` writes their tables and plots.
"""

from __future__ import annotations

from dataclasses import dataclass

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


METHODS: dict[str, MethodSpec] = {
    "safernav": MethodSpec("SAFER-Nav", "safernav", color="tab:blue", marker="*"),
    "safernav-segmenter": MethodSpec(
        "SAFER-Nav, segmenter masks", "safernav", color="tab:cyan", marker="p", segmented=True
    ),
    "vint": MethodSpec("ViNT", "vint", color="tab:red", marker="s"),
    "vint+care": MethodSpec("ViNT + CARE", "vint", care=True, color="teal", marker="D"),
    "nomad": MethodSpec("NoMaD", "nomad", color="tab:green", marker="o"),
    "nomad+care": MethodSpec("NoMaD + CARE", "nomad", care=True, color="olive", marker="h"),
    "safernav-direct": MethodSpec(
        "SAFER-Nav, direct path only", "safernav_direct", color="tab:purple", marker="v"
    ),
    "safernav-seg": MethodSpec(
        "SAFER-Nav, seg-only branch only", "safernav_seg", color="tab:orange", marker="^"
    ),
    "oracle": MethodSpec("Oracle planner (privileged)", None, color="k", marker="P"),
    "route": MethodSpec("Route follower (privileged, blind)", None, color="tab:brown", marker="X"),
}
# The safernav config switches each checkpoint role must have (paper §5.4 ablation).
ABLATION_SWITCHES = {
    "safernav": {"use_direct_path": True, "use_seg_only_branch": True},
    "safernav_direct": {"use_direct_path": True, "use_seg_only_branch": False},
    "safernav_seg": {"use_direct_path": False, "use_seg_only_branch": True},
}
CHECKPOINT_TYPES = {
    "vint": "vint",
    "nomad": "nomad",
    "safernav": "safernav",
    "safernav_direct": "safernav",
    "safernav_seg": "safernav",
}
