"""A planner-based expert on the known map: what the simulator's training trajectories come from.

1. Planning (:mod:`.planning`): A* on a clearance grid inflated by the robot's footprint, with a
   step cost rising near obstacles, then smoothing and resampling every 5 cm.
2. :class:`PurePursuit`: a pure-pursuit tracker at the robot's speed limits, 4 Hz (dt = 0.25 s:
   0.05 m per step at 0.2 m/s, the ``metric_waypoint_spacing`` the data is recorded with); it turns
   on the spot when the path heads more than 60 degrees away.
3. :class:`ReplanningTracker`: pure pursuit on the static map's path that re-plans around a moving
   obstacle it sees (the oracle's rule, shared by :func:`run_expert` and the benchmark's oracle).
4. :func:`run_expert`: plans, tracks with optional steering noise (an Ornstein-Uhlenbeck process
   on the angular speed) from an optionally randomized start, steps the :class:`DiffDriveRobot`
   (so the expert obeys the same kinematics and collisions as any policy), renders a frame at every
   recorded pose and returns the trajectory.
5. :func:`recovery_start`: recovery data. A run starts on the route (by preference a little before a
   turn), veers off open loop for a few steps (:class:`Veer`, towards the turn's inner wall: the
   drift a learned policy shows) and then the expert brings it back. The veer fits in the first
   ``context_size`` frames, which training uses only as context, never as the current frame of a
   pair (``train_on_episode_starts=False``), so no label shows the veer, only the recovery.

A layout's moving obstacle is left out of the static map; by default the expert acts as an oracle
that sees it: it re-plans around the obstacle's current pose (added to the map with
:func:`~.planning.add_box_clearance`) whenever the obstacle is near and has moved, and waits while
the obstacle blocks the way (``replan_radius=None`` ignores it instead).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import RobotSpec, get_robot
from .geometry import point_at_arclength, polyline_arclengths, wrap_angle
from .layouts import Layout
from .planning import (
    DEFAULT_MARGIN,
    ClearanceMap,
    NoPathError,
    add_box_clearance,
    clearance_map,
    inflation_radius,
    plan_on_grid,
)
from .render import Renderer
from .robot import CollisionCounter, DiffDriveRobot
from .scene import Box

REPLAN_RADIUS = 2.5  # m: the oracle re-plans around a moving obstacle closer than this ...
REPLAN_MIN_MOVE = 0.1  # m: ... once it has moved this far since the last plan


class PurePursuit:
    """Pure-pursuit path tracker producing (v, w) commands within the robot's limits."""

    def __init__(
        self,
        path: np.ndarray,
        spec: RobotSpec,
        *,
        lookahead: float = 0.3,
        turn_in_place_angle: float = np.radians(60),
    ) -> None:
        self.path = np.asarray(path, dtype=np.float64)
        self.arcs = polyline_arclengths(self.path)
        self.spec = spec
        self.lookahead = lookahead
        self.turn_in_place_angle = turn_in_place_angle
        self._index = 0

    def progress(self, position: np.ndarray, window: int = 40) -> float:
        """Arc length of the closest path point, searched a little ahead of the last one (so the
        tracker never jumps to a later, nearby part of a winding path)."""
        hi = min(self._index + window, len(self.path))
        distances = np.linalg.norm(self.path[self._index : hi] - position, axis=1)
        self._index += int(np.argmin(distances))
        return float(self.arcs[self._index])

    def command(self, pose: np.ndarray) -> tuple[float, float]:
        s = self.progress(pose[:2])
        target_s = min(s + self.lookahead, self.arcs[-1])
        target = np.array(
            [np.interp(target_s, self.arcs, self.path[:, 0]), np.interp(target_s, self.arcs, self.path[:, 1])]
        )
        delta = target - pose[:2]
        distance = float(np.hypot(*delta))
        alpha = float(wrap_angle(np.arctan2(delta[1], delta[0]) - pose[2]))
        v_max, w_max = self.spec.max_linear_speed, self.spec.max_angular_speed
        if abs(alpha) > self.turn_in_place_angle:
            return 0.0, float(np.sign(alpha) * w_max)
        curvature = 2.0 * np.sin(alpha) / max(distance, 1e-3)
        v = v_max
        if abs(curvature) * v > w_max:  # keep the arc, slow down to respect the turn-rate limit
            v = w_max / abs(curvature)
        return float(v), float(v * curvature)


class ReplanningTracker:
    """Pure pursuit on a path planned on the static map (``static_grid``, without the moving
    obstacle), as an oracle that sees the moving obstacle: :meth:`observe` re-plans around the
    obstacle's current pose whenever it is within ``replan_radius`` metres of the robot and has moved
    more than ``min_move`` since the last plan (``replan_radius=None``: never), and while no path
    exists :meth:`command` waits (0, 0) and every later :meth:`observe` in range tries again.

    ``path`` is the initial plan from ``start_xy``; raises :class:`~.planning.NoPathError` if there
    is none."""

    def __init__(
        self,
        static_grid: ClearanceMap,
        start_xy,
        goal_xy,
        spec: RobotSpec,
        inflation: float,
        *,
        replan_radius: float | None = REPLAN_RADIUS,
        min_move: float = REPLAN_MIN_MOVE,
    ) -> None:
        self.static_grid = static_grid
        self.goal_xy = goal_xy
        self.spec = spec
        self.inflation = inflation
        self.replan_radius = replan_radius
        self.min_move = min_move
        self.path = plan_on_grid(static_grid, start_xy, goal_xy, inflation)
        self.tracker = PurePursuit(self.path, spec)
        self.planned_obstacle_xy: np.ndarray | None = None  # the obstacle's centre at the last re-plan
        self.waiting = False

    @classmethod
    def on_layout(
        cls,
        layout: Layout,
        spec: RobotSpec,
        start_xy,
        goal_xy=None,
        *,
        margin: float = DEFAULT_MARGIN,
        **kwargs,
    ) -> ReplanningTracker:
        """On the layout's static map (every box but the moving obstacle), to ``goal_xy`` (default
        the layout's goal), inflated for ``spec`` by ``margin``."""
        ignore = [layout.dynamic.object_id] if layout.dynamic is not None else []
        grid = clearance_map(layout.world, ignore_ids=ignore)
        goal_xy = layout.goal if goal_xy is None else goal_xy
        return cls(grid, start_xy, goal_xy, spec, inflation_radius(spec, margin), **kwargs)

    def observe(self, obstacle: Box, robot_xy) -> None:
        """Re-plan around ``obstacle`` (the moving box at its current pose) if it is near and has
        moved, or if the robot is waiting for it."""
        if self.replan_radius is None:
            return
        near = np.linalg.norm(obstacle.center - robot_xy) < self.replan_radius
        moved = (
            self.planned_obstacle_xy is None
            or np.linalg.norm(obstacle.center - self.planned_obstacle_xy) > self.min_move
        )
        if near and (moved or self.waiting):
            grid = add_box_clearance(self.static_grid, obstacle)
            try:
                self.tracker = PurePursuit(
                    plan_on_grid(grid, robot_xy, self.goal_xy, self.inflation), self.spec
                )
                self.waiting = False
            except NoPathError:  # the obstacle blocks the way for now
                self.waiting = True
            self.planned_obstacle_xy = obstacle.center.copy()

    def command(self, pose: np.ndarray) -> tuple[float, float]:
        """(v, w): the tracker's command, or (0, 0) while waiting for the obstacle."""
        return (0.0, 0.0) if self.waiting else self.tracker.command(pose)


@dataclass
class ExpertRollout:
    """One expert episode: T recorded poses (before each step, plus the final one) and frames."""

    positions: np.ndarray  # (T, 2) metres, world frame (float32-representable values)
    yaws: np.ndarray  # (T,) radians
    commands: np.ndarray  # (T - 1, 2) clipped (v, w) applied after each recorded pose
    path: np.ndarray  # (K, 2) the planned path
    reached_goal: bool
    collisions: int  # contact onsets
    rgb: np.ndarray | None = None  # (T, H, W, 3) uint8
    traversable: np.ndarray | None = None  # (T, H, W) bool

    @property
    def num_frames(self) -> int:
        return len(self.positions)

    @property
    def path_length(self) -> float:
        return float(polyline_arclengths(self.positions)[-1])


def randomized_start(
    layout: Layout,
    spec: RobotSpec,
    rng: np.random.Generator,
    lateral: float = 0.2,
    yaw: float = 0.25,
    along: float = 0.3,
) -> np.ndarray:
    """The layout's start pose shifted by up to ``lateral``/``along`` metres and turned by up to
    ``yaw`` radians, at a pose where the footprint is well clear of the walls."""
    robot = DiffDriveRobot(spec, layout.start_pose)
    x, y, heading = layout.start_pose
    forward, left = (
        np.array([np.cos(heading), np.sin(heading)]),
        np.array([-np.sin(heading), np.cos(heading)]),
    )
    room = max(layout.width / 2 - spec.half_diagonal - 0.1, 0.0)
    for _ in range(20):
        xy = (
            np.array([x, y])
            + forward * rng.uniform(0, along)
            + left * rng.uniform(-1, 1) * min(lateral, room)
        )
        pose = np.array([xy[0], xy[1], heading + rng.uniform(-yaw, yaw)])
        sep, _ = robot.separations(layout.world, pose)
        if np.all(sep > 0.05):
            return pose
    return layout.start_pose.copy()


@dataclass(frozen=True)
class Veer:
    """An open-loop perturbation: from control step ``start_step``, for ``num_steps`` steps, the robot
    drives at full speed with angular speed ``angular_speed`` [rad/s] instead of the expert's command."""

    start_step: int
    num_steps: int
    angular_speed: float

    def active(self, step: int) -> bool:
        return self.start_step <= step < self.start_step + self.num_steps


def turn_arcs_and_signs(layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Route arc length of each turn (the route's inner vertices) and its sign (+1 left, -1 right)."""
    route = np.asarray(layout.route, dtype=np.float64)
    arcs = polyline_arclengths(route)[1:-1]
    segments = np.diff(route, axis=0)
    before, after = segments[:-1], segments[1:]
    cross = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    return arcs, np.sign(cross)


def recovery_start(
    layout: Layout,
    rng: np.random.Generator,
    *,
    lead_in_steps: int = 20,
    dt: float = 0.25,
    speed: float = 0.2,
    corner_fraction: float = 0.7,
    before_turn: tuple[float, float] = (0.3, 2.5),
    veer_steps: tuple[int, int] = (6, 16),
    heading_change: tuple[float, float] = (0.25, 0.8),
    before_end: tuple[float, float] | None = None,
) -> tuple[np.ndarray, Veer]:
    """Start pose (on the route centreline, along it) and :class:`Veer` of one recovery run.

    The veer ends at control step ``lead_in_steps`` (where the recovery's first labelled frame is).
    With probability ``corner_fraction`` (if the route turns) that point lies ``before_turn`` metres
    before a random turn and the veer heads towards the turn's inner wall (turning early into the
    corner); otherwise it lies anywhere on the route and veers either way. The veer lasts
    ``veer_steps`` steps and turns the robot by ``heading_change`` radians (drawn uniformly).

    ``before_end`` (metres): the point lies that far before the route's end instead, veering either
    way, so the expert's recovery runs into the goal: the last metres seen off the centreline, with
    the end wall close ahead, which a policy that drifts there meets and the other runs never show."""
    arcs, signs = turn_arcs_and_signs(layout)
    lead_in = lead_in_steps * dt * speed
    length = layout.route_length
    if before_end is not None:
        veer_at, sign = length - rng.uniform(*before_end), float(rng.choice([-1.0, 1.0]))
    elif len(arcs) and rng.uniform() < corner_fraction:
        turn = int(rng.integers(len(arcs)))
        veer_at, sign = arcs[turn] - rng.uniform(*before_turn), float(signs[turn])
    else:
        veer_at, sign = rng.uniform(lead_in, max(length - 1.0, lead_in)), float(rng.choice([-1.0, 1.0]))
    start_arc = float(np.clip(veer_at - lead_in, 0.0, length))
    point, heading = point_at_arclength(layout.route, start_arc)
    steps = int(rng.integers(veer_steps[0], veer_steps[1] + 1))
    steps = min(steps, lead_in_steps)
    turn_rate = sign * rng.uniform(*heading_change) / (steps * dt)
    start = np.array([point[0], point[1], float(heading)])
    return start, Veer(start_step=lead_in_steps - steps, num_steps=steps, angular_speed=float(turn_rate))


def _as_recorded(pose: np.ndarray) -> np.ndarray:
    """The pose as the dataset stores it (float32), so re-rendering a stored state reproduces the
    recorded frame bit for bit."""
    return pose.astype(np.float32).astype(np.float64)


def run_expert(
    layout: Layout,
    robot: RobotSpec | str = "robomaster",
    *,
    rng: np.random.Generator | int | None = None,
    height: int = 64,
    width: int = 85,
    render: bool = True,
    dt: float = 0.25,
    max_steps: int | None = None,
    randomize_start: bool = True,
    steering_noise: float = 0.1,
    goal_tolerance: float = 0.15,
    margin: float = DEFAULT_MARGIN,
    replan_radius: float | None = REPLAN_RADIUS,
    start_pose: np.ndarray | None = None,
    veer: Veer | None = None,
) -> ExpertRollout:
    """Plan on the layout's static map and drive the robot to the goal; record every step.

    ``steering_noise`` is the standard deviation [rad/s] of an Ornstein-Uhlenbeck perturbation of
    the angular speed (correlation 0.8 per step), which the tracker then corrects; with
    ``randomize_start`` the start pose is shifted and turned a little. Both make the episodes of one
    layout differ, and show the policy recoveries.

    With a moving obstacle the expert re-plans around its current pose whenever it is within
    ``replan_radius`` metres and has moved more than 10 cm since the last plan (an oracle that sees
    it, :class:`ReplanningTracker`; ``None``: ignore it), and waits while no path exists.

    ``start_pose`` replaces the layout's (randomized) start; ``veer`` overrides the expert's command
    for a few steps (recovery data, :func:`recovery_start`).
    """
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    spec = get_robot(robot)
    if start_pose is not None:
        start = np.asarray(start_pose, dtype=np.float64).copy()
    else:
        start = randomized_start(layout, spec, rng) if randomize_start else layout.start_pose.copy()
    dynamic = layout.dynamic
    planner = ReplanningTracker.on_layout(layout, spec, start[:2], margin=margin, replan_radius=replan_radius)
    bot = DiffDriveRobot(spec, start)
    counter = CollisionCounter()
    renderer = Renderer(spec.camera, height, width) if render else None
    if dynamic is not None:
        dynamic.reset(layout.world)
    max_steps = (
        max_steps
        if max_steps is not None
        else int(3 * layout.route_length / (spec.max_linear_speed * dt)) + 40
    )
    poses, commands, frames = [], [], []
    noise, rho = 0.0, 0.8
    reached = False
    for step in range(max_steps + 1):
        if dynamic is not None:
            dynamic.update(layout.world, step * dt, bot.pose, spec.half_size)
            planner.observe(layout.world.box(dynamic.object_id), bot.pose[:2])
        recorded = _as_recorded(bot.pose)
        poses.append(recorded)
        if renderer is not None:
            frames.append(renderer.render(layout.world, recorded))
        if np.linalg.norm(bot.pose[:2] - layout.goal) < goal_tolerance:
            reached = True
            break
        if step == max_steps:
            break
        v, w = planner.command(bot.pose)
        if veer is not None and veer.active(step):
            v, w = spec.max_linear_speed, veer.angular_speed
        noise = rho * noise + steering_noise * np.sqrt(1 - rho**2) * rng.standard_normal()
        result = bot.step(layout.world, v, w + (noise if v > 0 else 0.0), dt)
        counter.update(result.in_contact)
        commands.append((result.v, result.w))
    poses = np.array(poses)
    return ExpertRollout(
        positions=poses[:, :2],
        yaws=poses[:, 2],
        commands=np.array(commands, dtype=np.float64).reshape(-1, 2),
        path=planner.path,
        reached_goal=reached,
        collisions=counter.count,
        rgb=np.stack([f.rgb for f in frames]) if frames else None,
        traversable=np.stack([f.traversable for f in frames]) if frames else None,
    )
