"""scripts/collision_anatomy.py: the bearing and the shares it classifies collision onsets with."""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location(
    "collision_anatomy", Path(__file__).parents[1] / "scripts" / "collision_anatomy.py"
)
anatomy = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(anatomy)


def test_bearing_is_relative_to_the_heading_and_wraps():
    pose = np.array([0.0, 0.0, math.pi / 2])  # facing +y
    assert anatomy.bearing_deg(pose, np.array([0.0, 1.0])) == pytest.approx(0.0)
    assert anatomy.bearing_deg(pose, np.array([1.0, 0.0])) == pytest.approx(-90.0)  # on the right
    assert anatomy.bearing_deg(np.array([0.0, 0.0, math.pi]), np.array([1.0, -1e-9])) == pytest.approx(180.0)


def test_summary_shares_of_box_onsets():
    def record(surface, bearing, shares, gamma):
        return {
            "surface": surface,
            "bearing_deg": bearing,
            "gamma": gamma,
            **{f"share_{b}_before": s for b, s in zip(anatomy.STEPS_BEFORE, shares, strict=True)},
        }

    records = [
        record("box", 10.0, (0.1, 0.1, 0.1), 0.3),
        record("box", -45.0, (0.0, 0.02, 0.1), 0.3),
        record("box", 120.0, (0.0, 0.0, 0.0), 0.1),
        record("box", -29.0, (0.001, 0.2, 0.0), 0.3),
        record("wall", 0.0, (0.0, 0.0, 0.0), 0.0),  # not a box: left out of the shares
    ]
    summary = anatomy.summarize(records, gamma_max=0.3)
    assert summary["onsets"] == 5 and summary["box_onsets"] == 4
    assert (summary["front"], summary["side"], summary["behind"]) == (0.5, 0.25, 0.25)
    assert summary["in_view_1_before"] == 0.25  # 0.001 is under the 0.5 % threshold
    assert summary["in_view_4_before"] == 0.75
    assert summary["in_view_at_none"] == 0.25
    assert summary["gamma_at_max"] == 0.75 and summary["gamma_median"] == 0.3
    assert "gamma_at_max" not in anatomy.summarize(records, gamma_max=None)
