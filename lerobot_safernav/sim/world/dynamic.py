"""Moving obstacles: a robot-sized box whose pose is a deterministic function of time and of the
ego robot's progress along the route, updated once per step by whoever steps the world."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import project_to_polyline, rect_separation
from .scene import World


@dataclass
class DynamicObstacle:
    """A robot-sized box that moves along a straight line from ``start`` to ``stop`` at ``speed``.

    * ``"corner_appear"``: waits in a side corridor until the ego robot's route arc length reaches
      ``trigger_arc`` (2-3 m before the opening), then drives out across the main corridor and
      stops at ``stop`` (in the ego's path).
    * ``"front_approach"``: starts far ahead on the route, drives head-on towards the ego robot once
      the ego's route arc reaches ``trigger_arc``, and stops for good once the route gap to the ego
      is below ``stop_gap`` or it reaches ``stop``.

    Call :meth:`reset` at the start of an episode and :meth:`update` once per step with increasing
    ``t``; the state is only the trigger time, the distance travelled and whether it has stopped,
    so the same ego trajectory always gives the same obstacle motion.
    """

    scenario: str
    object_id: int
    route: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    yaw: float
    speed: float = 0.25
    trigger_arc: float = 0.0  # ego route arc length at which the obstacle starts moving
    stop_gap: float = 0.0  # front_approach: stop when the route gap to the ego is below this
    _trigger_time: float | None = field(default=None, repr=False)
    _stop_progress: float | None = field(default=None, repr=False)
    _progress: float = field(default=0.0, repr=False)
    _last_time: float | None = field(default=None, repr=False)

    def reset(self, world: World) -> None:
        """Back to the start pose, untriggered (call at the start of every episode)."""
        self._trigger_time = None
        self._stop_progress = None
        self._progress = 0.0
        self._last_time = None
        world.set_box_pose(self.object_id, self.start, self.yaw)

    def _center_at(self, progress: float) -> np.ndarray:
        return self.start + (self.stop - self.start) * (progress / max(self.path_length, 1e-9))

    @property
    def path_length(self) -> float:
        return float(np.linalg.norm(self.stop - self.start))

    def update(self, world: World, t: float, ego_pose, ego_half_size=None) -> tuple[np.ndarray, float]:
        """Pose (centre (2,), yaw) of the obstacle at time ``t`` [s] given the ego pose (x, y, yaw).

        With ``ego_half_size`` (the ego footprint's half extents) the obstacle waits instead of
        driving into the ego robot, as the paper's teleoperated robot would: it then resumes from
        where it waited, so the motion stays a function of the ego trajectory.
        """
        ego_pose = np.asarray(ego_pose, dtype=np.float64)
        ego_arc, _ = project_to_polyline(self.route, ego_pose[:2])
        if self._trigger_time is None and ego_arc >= self.trigger_arc:
            self._trigger_time = float(t)
        progress = self._progress
        if self._stop_progress is None and self._trigger_time is not None and self._last_time is not None:
            progress = min(
                progress + self.speed * max(t - max(self._last_time, self._trigger_time), 0.0),
                self.path_length,
            )
        self._last_time = float(t)
        center = self._center_at(progress)
        if ego_half_size is not None and progress > self._progress:
            box = world.box(self.object_id)
            sep, _ = rect_separation(
                ego_pose[:2],
                np.asarray(ego_half_size),
                ego_pose[2],
                center[None],
                box.half_size[None],
                np.array([self.yaw]),
            )
            if sep[0] < 0.05:
                progress, center = self._progress, self._center_at(self._progress)
        self._progress = progress
        if self.stop_gap > 0.0 and self._stop_progress is None:
            obstacle_arc, _ = project_to_polyline(self.route, center)
            if obstacle_arc - ego_arc <= self.stop_gap:
                self._stop_progress = progress
        world.set_box_pose(self.object_id, center, self.yaw)
        return center, self.yaw
