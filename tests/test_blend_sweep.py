"""scripts/blend_sweep.py: the controller waypoint it sweeps at, and refusing to resume another run."""

import dataclasses
import importlib.util
import json
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "blend_sweep", Path(__file__).parents[1] / "scripts" / "blend_sweep.py"
)
blend_sweep = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(blend_sweep)


def test_waypoint_index_changes_only_the_controller_waypoint():
    study = blend_sweep.corridor_settings(12, 3, (8.0, 16.0))
    moved = blend_sweep.corridor_settings(12, 3, (8.0, 16.0), waypoint_index=2)
    assert study.waypoint_index == 1 and moved.waypoint_index == 2  # the full scale's, and ViNT's 2
    assert dataclasses.replace(moved, waypoint_index=1) == study
    assert (study.trials, study.seed, tuple(study.random_length_range)) == (12, 3, (8.0, 16.0))


def test_a_resumed_run_with_other_settings_is_refused_naming_the_field(tmp_path):
    settings = blend_sweep.corridor_settings(12, 3, (8.0, 16.0), waypoint_index=1)
    stored = json.loads(json.dumps(dataclasses.asdict(settings)))
    results_file = tmp_path / "paper" / "results.json"
    blend_sweep.check_same_settings(results_file, stored, settings)  # the same run: resumed silently
    blend_sweep.check_same_settings(results_file, {"seed": 3}, settings)  # fields it lacks are not judged
    for key, value in (("waypoint_index", 2), ("seed", 0), ("trials", 100)):
        with pytest.raises(SystemExit) as error:
            blend_sweep.check_same_settings(results_file, {**stored, key: value}, settings)
        message = str(error.value)
        assert str(results_file) in message
        assert f"run with {key}={value!r}, this sweep asks {key}={stored[key]!r}" in message


_PLOT_SPEC = importlib.util.spec_from_file_location(
    "plot_waypoint_comparison", Path(__file__).parents[1] / "scripts" / "plot_waypoint_comparison.py"
)
plot = importlib.util.module_from_spec(_PLOT_SPEC)
_PLOT_SPEC.loader.exec_module(plot)


def _sweep(seed, trials, settings, **extra):
    rows = [
        {"setting": s, "trials": trials, "goals": i, "collisions_per_run": 0.1 * i}
        for i, s in enumerate(settings)
    ]
    return {"seed": seed, "rows": rows, "baseline": {"method": "gnm", "collisions_per_run": 1.8}, **extra}


def test_comparison_pairs_the_shared_settings_and_refuses_other_corridors(tmp_path):
    old, new = tmp_path / "old.json", tmp_path / "new.json"
    old.write_text(
        json.dumps(_sweep(0, 100, ["g0", "paper", "g10"]))
    )  # written before waypoints were recorded
    new.write_text(json.dumps(_sweep(0, 100, ["paper", "g10"], waypoint_index=1)))
    sweeps = [plot.load_sweep(old), plot.load_sweep(new)]
    assert [s["waypoint_index"] for s in sweeps] == [2, 1]
    assert [s["baseline"]["waypoint_index"] for s in sweeps] == [2, 1]
    rows = plot.paired_rows("1000", sweeps, [old, new])
    assert list(rows) == ["paper", "g10"]
    assert [r["collisions_per_run"] for r in rows["g10"]] == [0.2, 0.1]
    other = tmp_path / "other.json"
    other.write_text(json.dumps(_sweep(1, 60, ["paper"], waypoint_index=1)))
    with pytest.raises(SystemExit, match=f"{other} is on other corridors"):
        plot.paired_rows("1000", [sweeps[0], plot.load_sweep(other)], [old, other])
    with pytest.raises(SystemExit, match="no such sweep.json"):
        plot.load_sweep(tmp_path / "missing.json")
