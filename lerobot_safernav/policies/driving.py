"""How a policy is driven over a topomap (ViNT's ``navigate.py``): the defaults of the settings every
policy config saves (``waypoint_index``, ``localization_radius``, ``close_threshold``) and the rule that
resolves them. Kept free of the deployment runtime, which the policy configs must not import."""

from __future__ import annotations

from typing import NamedTuple

DEFAULT_WAYPOINT_INDEX = 2  # navigate.py --waypoint: "the middle waypoint is a good default"
DEFAULT_CLOSE_THRESHOLD = 3.0  # navigate.py --close-threshold (temporal distance, in frames)
DEFAULT_RADIUS = 4  # navigate.py --radius (nodes searched on each side of the localization)


class DrivingSettings(NamedTuple):
    """How a policy is driven over a topomap: the waypoint the PD controller steers to (0-based), the
    nodes searched on each side of the localization, and the temporal distance that counts as close."""

    waypoint_index: int
    radius: int
    close_threshold: float


def driving_settings(
    policy_config=None,
    waypoint_index: int | None = None,
    radius: int | None = None,
    close_threshold: float | None = None,
) -> DrivingSettings:
    """Each value given explicitly (a flag, a ROS parameter) wins; else the policy config's (saved with
    the checkpoint, so a checkpoint tuned for another waypoint is driven as it was tuned); else
    navigate.py's default (a config without the field, e.g. a stand-in)."""

    def pick(value, field: str, default):
        if value is not None:
            return value
        saved = getattr(policy_config, field, None)
        return default if saved is None else saved

    return DrivingSettings(
        int(pick(waypoint_index, "waypoint_index", DEFAULT_WAYPOINT_INDEX)),
        int(pick(radius, "localization_radius", DEFAULT_RADIUS)),
        float(pick(close_threshold, "close_threshold", DEFAULT_CLOSE_THRESHOLD)),
    )
