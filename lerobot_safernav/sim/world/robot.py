"""Differential-drive robot: unicycle kinematics, rectangle-footprint collisions, contact counting.

* Commands (v, w) are clipped to the robot's limits (the paper: 0.2 m/s and 0.8 rad/s for every
  platform). By default v is clipped to [0, v_max] like ViNT's PD controller, which never
  reverses; pass ``min_linear_speed=-0.2`` to allow reversing.
* A step of ``dt`` seconds is integrated exactly along circular arcs in ``substeps`` pieces.
* The footprint is the robot's oriented rectangle (length x width from :data:`ROBOTS`), centred on
  the pose. If a sub-step would make it overlap any box (walls, obstacles, the moving robot), the
  robot stops at the contact (found by bisection to ~1e-3 of a sub-step, i.e. ~0.01 mm) and never
  passes through. What it does with the rest of the blocked sub-step is the contact model:

  - ``"stop"`` (default): it only turns on the spot, if the turned footprint is free. Rigid and
    conservative; a robot whose corner is pressed into a wall may be unable to turn away without
    reversing.
  - ``"slide"``: it also slides along the obstacle (the remaining motion minus its component into
    the obstacle) and may pivot about the contact (turn, then be pushed out by at most 2 cm), as a
    real robot scraping along a wall does. Use it in closed-loop evaluation with policies that
    never reverse (ViNT's PD controller), so one contact does not end the run.

* If a moving obstacle drives into the robot, the robot is pushed out along the minimum
  translation vector before it moves.
* Contact with hysteresis, per object: a contact with a box starts when the footprint comes within
  ``contact_tolerance`` (2 mm) of it and ends only once it is more than ``release_distance`` (1 cm)
  away, so grinding along a wall (touching, 0.5 mm off, touching) is one contact, and a box passed
  within 1 cm while the robot grinds a wall is not touched. :class:`CollisionCounter` counts
  contact onsets, a new contact after at least one step free of contact, which is how the paper
  counts collisions per run (not steps spent touching).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import RobotSpec, get_robot
from .geometry import rect_gap, rect_separation, wrap_angle
from .scene import World

CONTACT_MODELS = ("stop", "slide")


def integrate_unicycle(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    """Exact unicycle motion over ``dt`` seconds at constant (v, w): a circular arc (or a line)."""
    x, y, yaw = pose
    if abs(w) < 1e-9:
        return np.array([x + v * np.cos(yaw) * dt, y + v * np.sin(yaw) * dt, yaw])
    new_yaw = yaw + w * dt
    radius = v / w
    return np.array(
        [x + radius * (np.sin(new_yaw) - np.sin(yaw)), y - radius * (np.cos(new_yaw) - np.cos(yaw)), new_yaw]
    )


@dataclass
class StepResult:
    """What one :meth:`DiffDriveRobot.step` did."""

    pose: np.ndarray  # (3,) x, y, yaw after the step (yaw wrapped to [-pi, pi))
    v: float  # commanded linear speed after clipping [m/s]
    w: float  # commanded angular speed after clipping [rad/s]
    in_contact: bool  # touching a box after the step (with hysteresis, see the module docstring)
    contact_ids: list[int]  # object ids of the boxes in contact
    blocked: bool  # the commanded motion was cut short by a contact
    distance: float  # path length travelled during the step [m]
    clearance: float  # smallest SAT separation to any nearby box after the step [m] (inf if none)


class DiffDriveRobot:
    """A robot with a rectangular footprint moving among a world's boxes."""

    def __init__(
        self,
        spec: RobotSpec | str,
        pose,
        *,
        substeps: int = 5,
        min_linear_speed: float = 0.0,
        contact_model: str = "stop",
        contact_tolerance: float = 0.002,
        release_distance: float = 0.01,
    ) -> None:
        if contact_model not in CONTACT_MODELS:
            raise ValueError(f"contact_model must be one of {CONTACT_MODELS}, got {contact_model!r}")
        self.spec = get_robot(spec)
        self.half_size = self.spec.half_size
        self.substeps = int(substeps)
        self.min_linear_speed = float(min_linear_speed)
        self.contact_model = contact_model
        self.contact_tolerance = float(contact_tolerance)
        self.release_distance = float(release_distance)
        self.reset(pose)

    def reset(self, pose) -> None:
        self.pose = np.asarray(pose, dtype=np.float64).copy()
        self._contact_ids: set[int] = set()

    def clip_command(self, v: float, w: float) -> tuple[float, float]:
        """(v, w) clipped to [min_linear_speed, v_max] x [-w_max, w_max]."""
        v = float(np.clip(v, self.min_linear_speed, self.spec.max_linear_speed))
        w = float(np.clip(w, -self.spec.max_angular_speed, self.spec.max_angular_speed))
        return v, w

    def separations(
        self, world: World, pose=None, candidates: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """SAT separation (N,) and normals (N, 2, pointing from each box to the robot) of the
        footprint at ``pose`` to the world's boxes (or to the ``candidates`` indices only)."""
        pose = self.pose if pose is None else pose
        b = world.arrays
        index = slice(None) if candidates is None else candidates
        return rect_separation(
            pose[:2], self.half_size, pose[2], b.centers[index], b.halves[index], b.yaws[index]
        )

    def gaps(self, world: World, pose, candidates: np.ndarray) -> np.ndarray:
        """SAT separation of the footprint at ``pose`` to the candidate boxes (no normals: fast)."""
        b = world.arrays
        return rect_gap(
            pose,
            self.half_size,
            float(pose[2]),
            b.centers[candidates],
            b.halves[candidates],
            b.yaws[candidates],
        )

    def _nearby(self, world: World, reach: float) -> np.ndarray:
        """Indices of boxes whose bounding circle comes within ``reach`` of the footprint's and that
        reach down below the robot's top: the robot passes under a box whose base is above its height
        (a wall panel hung above the floor), so that box is never touched."""
        boxes = world.arrays
        if len(boxes) == 0:
            return np.zeros(0, dtype=np.int64)
        box_radius = np.linalg.norm(boxes.halves, axis=1)
        distance = np.linalg.norm(boxes.centers - self.pose[:2], axis=1)
        near = distance < box_radius + self.spec.half_diagonal + reach
        return np.flatnonzero(near & (boxes.bases < self.spec.height_m))

    def _free(self, world: World, pose: np.ndarray, candidates: np.ndarray) -> bool:
        return len(candidates) == 0 or bool(self.gaps(world, pose, candidates).min() > 0.0)

    def _pushed_out(
        self, world: World, pose: np.ndarray, candidates: np.ndarray, max_push: float, iterations: int = 4
    ) -> np.ndarray | None:
        """``pose`` moved out of any box it overlaps along the minimum translation vectors, or
        None if that takes more than ``max_push`` metres or does not converge."""
        pose = pose.copy()
        pushed = 0.0
        for _ in range(iterations):
            if self._free(world, pose, candidates):
                return pose
            sep, normal = self.separations(world, pose, candidates)
            worst = int(np.argmin(sep))
            pose[:2] += normal[worst] * (-sep[worst] + 1e-5)
            pushed += -sep[worst]
            if pushed > max_push:
                return None
        return pose if self._free(world, pose, candidates) else None

    def _finish_blocked_substep(
        self, world: World, pose: np.ndarray, rest: np.ndarray, candidates: np.ndarray
    ) -> np.ndarray:
        """Pose after the part ``rest`` (dx, dy, dyaw) of a sub-step that the contact blocked."""
        turned = pose + np.array([0.0, 0.0, rest[2]])
        if self.contact_model == "slide":
            sep, normal = self.separations(world, pose, candidates)
            n = normal[int(np.argmin(sep))]
            into = min(float(rest[:2] @ n), 0.0)
            slid = turned + np.array([*(rest[:2] - into * n), 0.0])
            if self._free(world, slid, candidates):
                return slid
            pivoted = self._pushed_out(world, turned, candidates, max_push=0.02)
            if pivoted is not None:
                return pivoted
        if rest[2] != 0.0 and self._free(world, turned, candidates):
            return turned
        return pose

    def contacts(self, world: World, candidates: np.ndarray | None = None) -> tuple[list[int], float]:
        """Object ids of the boxes in contact (with each box's own hysteresis) and the smallest separation."""
        candidates = self._nearby(world, self.release_distance) if candidates is None else candidates
        if len(candidates) == 0:
            return [], float("inf")
        sep = self.gaps(world, self.pose, candidates)
        ids = world.arrays.ids[candidates]
        touching_before = np.isin(ids, list(self._contact_ids))
        threshold = np.where(touching_before, self.release_distance, self.contact_tolerance)
        return [int(i) for i in ids[sep < threshold]], float(sep.min())

    def step(self, world: World, v: float, w: float, dt: float = 0.25) -> StepResult:
        """Apply (v, w) for ``dt`` seconds; stop at contacts instead of penetrating."""
        v, w = self.clip_command(v, w)
        reach = abs(v) * dt + self.spec.half_diagonal * abs(w) * dt + self.release_distance + 0.03
        candidates = self._nearby(world, reach)
        pushed = self._pushed_out(world, self.pose, candidates, max_push=np.inf, iterations=8)
        if pushed is not None:
            self.pose = pushed
        start = self.pose.copy()
        h = dt / self.substeps
        blocked = False
        for _ in range(self.substeps):
            target = integrate_unicycle(self.pose, v, w, h)
            if self._free(world, target, candidates):
                self.pose = target
                continue
            blocked = True
            # Bisection on the fraction of the sub-step that stays free: the contact point.
            lo, hi = 0.0, 1.0
            for _ in range(10):
                mid = (lo + hi) / 2
                if self._free(world, integrate_unicycle(self.pose, v, w, mid * h), candidates):
                    lo = mid
                else:
                    hi = mid
            contact_pose = integrate_unicycle(self.pose, v, w, lo * h)
            rest = integrate_unicycle(contact_pose, v, w, (1.0 - lo) * h) - contact_pose
            self.pose = self._finish_blocked_substep(world, contact_pose, rest, candidates)
        distance = float(abs(v) * dt) if not blocked else float(np.linalg.norm(self.pose[:2] - start[:2]))
        self.pose[2] = float(wrap_angle(self.pose[2]))
        contact_ids, clearance = self.contacts(world, candidates)
        self._contact_ids = set(contact_ids)
        return StepResult(
            pose=self.pose.copy(),
            v=v,
            w=w,
            in_contact=bool(contact_ids),
            contact_ids=contact_ids,
            blocked=blocked,
            distance=distance,
            clearance=clearance,
        )


@dataclass
class CollisionCounter:
    """Counts collision onsets: a step in contact that follows a step without contact."""

    count: int = 0
    onset_steps: list[int] = field(default_factory=list)
    _in_contact: bool = False
    _steps: int = 0

    def update(self, in_contact: bool) -> bool:
        """Record one step; returns True if a new collision started at this step."""
        onset = bool(in_contact) and not self._in_contact
        if onset:
            self.count += 1
            self.onset_steps.append(self._steps)
        self._in_contact = bool(in_contact)
        self._steps += 1
        return onset

    def reset(self) -> None:
        self.count = 0
        self.onset_steps = []
        self._in_contact = False
        self._steps = 0
