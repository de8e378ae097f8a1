"""scripts/localization_probe.py: candidate distances by their node offset from the robot's node."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location(
    "localization_probe", Path(__file__).parents[1] / "scripts" / "localization_probe.py"
)
probe = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(probe)

ARCS = np.arange(10) * 0.3  # nodes 0.3 m apart


def test_offsets_are_relative_to_the_node_nearest_the_robot_and_truth_is_the_arc_gap_in_steps():
    steps = [
        {"arc": 0.95, "start": 1, "distances": [7.0, 2.0, 1.5, 4.0]},  # nearest node 3 (0.9 m)
        {"arc": 2.1, "start": 4, "distances": [9.0, 3.0, 5.0, 6.0]},  # nearest node 7 (2.1 m)
    ]
    rows = probe.offset_records(steps, ARCS, spacing=0.2)
    assert [r[0] for r in rows] == [-2, -1, 0, 1, -3, -2, -1, 0]
    assert [r[1] for r in rows] == [7.0, 2.0, 1.5, 4.0, 9.0, 3.0, 5.0, 6.0]
    assert rows[0][2] == pytest.approx((0.95 - 0.3) / 0.2)
    assert rows[3][2] == pytest.approx((1.2 - 0.95) / 0.2)
    # argmins: node 3 (offset 0), node 5 (offset -2)
    assert probe.argmin_offsets(steps, ARCS) == [0, -2]


def test_summary_means_per_offset_and_the_share_of_argmins_behind():
    steps = [
        {"arc": 0.9, "start": 2, "distances": [4.0, 1.0, 3.0]},
        {"arc": 0.9, "start": 2, "distances": [2.0, 3.0, 1.0]},
        {"arc": 0.9, "start": 2, "distances": [0.5, 3.0, 5.0]},
    ]
    summary = probe.summarize(steps, ARCS, spacing=0.3)
    by = summary["distance_by_offset"]
    assert set(by) == {"-1", "0", "1"}
    assert by["-1"]["mean"] == pytest.approx(6.5 / 3, abs=1e-3) and by["-1"]["n"] == 3
    assert by["0"]["mean"] == pytest.approx(7.0 / 3, abs=1e-3) and by["0"]["true"] == pytest.approx(0.0)
    assert by["1"]["true"] == pytest.approx(1.0)
    assert summary["argmin_offset"] == {"-1": pytest.approx(1 / 3, abs=1e-3), "0": pytest.approx(1 / 3, abs=1e-3),
                                        "1": pytest.approx(1 / 3, abs=1e-3)}  # fmt: skip
    assert summary["argmin_behind_share"] == pytest.approx(1 / 3, abs=1e-3)


def test_the_approach_summary_leaves_out_decisions_after_a_collision_near_the_goal():
    env = {
        "node_arcs": ARCS.tolist(),
        "episodes": [
            {
                "trial": 0,
                "success": False,
                "end_reason": "stuck",
                "steps": [
                    {"arc": 0.3, "start": 0, "distances": [3.0, 1.0, 2.0, 4.0], "collisions": 1},  # a corner
                    {"arc": 2.4, "start": 6, "distances": [3.0, 1.0, 2.0, 4.0], "collisions": 1},
                    {"arc": 2.5, "start": 6, "distances": [1.0, 9.0, 9.0, 9.0], "collisions": 2},
                    {"arc": 2.45, "start": 6, "distances": [9.0, 1.0, 9.0, 9.0], "collisions": 2},
                ],
            }
        ],
    }
    report = probe.report({"spacing": 0.2, "envs": {"CY": env}}, end_m=1.0)["CY"]
    assert report["goals"] == "0/1" and report["all"]["decisions"] == 4
    assert report["last_1_m"]["decisions"] == 1 and report["last_1_m"]["argmin_offset"] == {"-1": 1.0}
