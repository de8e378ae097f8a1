"""The closed-loop corridor task, and the gymnasium env that ``lerobot-eval`` runs.

**Trials mirror the paper's protocol** (§5.1): a corridor ("building": walls, lighting, landmarks,
from a fixed ``building_seed``) is traversed once without obstacles by the planner expert and a
topological map is recorded on that run (a goal image every ``topomap_every`` = 6 frames = 1.5 s
at 4 Hz, as ViNT's ``create_topomap.py`` records one image per second of a bag played at 1.5x).
Each trial then places OOD obstacles at random positions along the same route (drawn with the
trial's ``obstacle_seed``; they are not in the topomap) or, for the dynamic scenarios, a moving
robot, and starts the robot from a slightly randomized pose. TE and CY have a fixed geometry, so the
obstacles of ``make_layout(name, obstacle_seed)`` are copied into the building
(:func:`trial_layouts`). Random corridors change geometry with the seed, so there every trial is a
new corridor (building seed = obstacle seed). ``goal_at_m`` (short runs) ends the topomap at the
first node that far along the route and leaves out the boxes beyond 1.5 m before it.

:class:`CorridorTask` is the simulation shared by the env and by ``runner.py``: robot kinematics
with ``"slide"`` contacts (a policy that never reverses is not ended by one graze), collision
onsets with obstacles (the paper's collisions per run) and wall-contact onsets apart, path length, time, route progress and the episode's end:

* ``goal_node``: the localization claims the goal node (:meth:`CorridorTask.claim_goal`);
  success iff the robot is then within ``success_radius`` (0.75 m) of the goal node's pose. ViNT's
  rule (the policy's localization) localizes at the goal node once the node *before* it is within the
  close threshold, so even a perfect localization claims up to one node spacing + 3 steps early
  (0.3 + 0.15 m at 0.05 m per step; 1 + 0.6 m with 1 m nodes at 0.2 m per step); the privileged
  localization claims only once the goal node itself is within the threshold
  (:func:`privileged_subgoal`). 0.75 m leaves room for a learned distance's error and still needs
  TE's doorway (1 m before the goal) passed; a claim farther away is a ``false_arrival``;
* ``stuck``: route progress has not grown by ``stuck_progress_m`` (0.2 m) for ``stuck_seconds``;
* ``timeout``: ``timeout_factor`` (3) x the expert's traversal time.

:class:`SaferNavCorridorEnv` (gym id :data:`GYM_ID`) is the task as a gymnasium env for
``lerobot-eval --env.type=safernav_corridor``. Its action is a policy's flattened metric waypoints
(20 = 5 x (x, y, cos, sin), metres, robot frame); waypoint 2 goes through ViNT's PD controller
(dt 0.25 s, 0.2 m/s, 0.8 rad/s), then 0.25 s of kinematics. Its observation holds the camera frame,
the exact traversability mask and the goal image of the current **subgoal**, which the env picks with
**privileged localization**: ViNT's rule (``navigation.chosen_candidate`` over the ``radius``
window, close threshold 3 steps) applied to the *true* temporal distances along the route (of the
nodes ahead of the robot) instead of the policy's predictions, because ``lerobot-eval`` calls ``select_action`` with one goal per step and
cannot score candidates. The full protocol, localization by the policy's own distances, is the
runner's (``safernav-sim benchmark``). Reward = route progress of the step [m]; ``info`` has
``is_success``, ``collisions`` (onsets of contact with an obstacle: a box or the moving robot),
``wall_contacts`` (onsets of contact with a wall), ``moving_obstacle_collisions``,
``path_length`` [m], ``time`` [s], ``progress`` [m] and ``end_reason``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import zlib
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_safernav import schema
from lerobot_safernav.deploy import navigation
from lerobot_safernav.sim.world.camera import RobotSpec, get_robot
from lerobot_safernav.sim.world.expert import randomized_start, run_expert
from lerobot_safernav.sim.world.geometry import project_to_polyline
from lerobot_safernav.sim.world.layouts import Layout, make_layout
from lerobot_safernav.sim.world.planning import plan_path
from lerobot_safernav.sim.world.render import Frame, Renderer
from lerobot_safernav.sim.world.robot import CollisionCounter, DiffDriveRobot
from lerobot_safernav.sim.world.scene import KIND_BOX, KIND_NAMES, KIND_ROBOT, KIND_WALL

from .datagen import METRIC_WAYPOINT_SPACING

GYM_ID = "lerobot_safernav/SaferNavCorridor-v0"
DT = navigation.DEFAULT_DT  # s per step: the policies' 4 Hz
TOPOMAP_EVERY = 6  # frames between topomap nodes: 1.5 s at 4 Hz (ViNT's create_topomap at -r 1.5)
DEFAULT_BUILDING_SEEDS = {"te": 0, "cy": 1, "random": 0}  # TE and CY are different buildings
DYNAMIC_SCENARIOS = ("corner_appear", "front_approach")
GOAL_CLEARANCE_M = 1.5  # m before a shortened route's goal node without boxes
# Action box half-width [m]: 5 waypoints 0.25 s apart at 0.2 m/s span 0.25 m. Larger values are
# accepted as they are: beyond 0.05 m ahead the PD controller saturates and only uses the direction.
ACTION_LIMIT_M = 1.0


# --------------------------------------------------------------------------------------------
# Trials: the building, its obstacle-free twin for the topomap, the obstacles of one trial


@dataclass(frozen=True)
class ScenarioSpec:
    """What a trial is run in. ``layout``: ``te``, ``cy`` or ``random``; ``dynamic``: a CY moving
    robot scenario (``corner_appear`` / ``front_approach``, no static boxes, as in the paper);
    ``layout_kwargs``: extra :func:`~.world.random_layout` arguments as (name, value) pairs."""

    layout: str = "te"
    obstacles: bool = True
    dynamic: str | None = None
    building_seed: int | None = None
    layout_kwargs: tuple[tuple[str, object], ...] = ()

    def __post_init__(self) -> None:
        if self.layout not in DEFAULT_BUILDING_SEEDS:
            raise ValueError(f"layout must be one of {sorted(DEFAULT_BUILDING_SEEDS)}, got {self.layout!r}")
        if self.dynamic is not None and (self.layout != "cy" or self.dynamic not in DYNAMIC_SCENARIOS):
            raise ValueError(
                f"dynamic scenarios {DYNAMIC_SCENARIOS} run in the cy layout, got {self.layout!r}/{self.dynamic!r}"
            )

    @property
    def name(self) -> str:
        return self.layout.upper() + (f"-{self.dynamic}" if self.dynamic else "")

    @property
    def fixed_geometry(self) -> bool:
        return self.layout in ("te", "cy")

    def building(self, obstacle_seed: int) -> int:
        """The building seed of a trial (random corridors: a new corridor per trial)."""
        if not self.fixed_geometry:
            return int(obstacle_seed)
        return DEFAULT_BUILDING_SEEDS[self.layout] if self.building_seed is None else int(self.building_seed)


def _layout(spec: ScenarioSpec, seed: int, *, obstacles: bool, dynamic: str | None) -> Layout:
    kwargs = dict(spec.layout_kwargs)
    if dynamic is not None:
        kwargs["dynamic"] = dynamic
    return make_layout(spec.layout, seed, obstacles=obstacles, **kwargs)


def free_layout(spec: ScenarioSpec, building_seed: int) -> Layout:
    """The obstacle-free building the topomap is recorded in."""
    return _layout(spec, building_seed, obstacles=False, dynamic=None)


def copy_obstacles(donor: Layout, target: Layout, max_arc: float | None = None) -> Layout:
    """Add ``donor``'s obstacle boxes and moving robot to ``target`` (same route and width):
    the trial's obstacles in the building's corridor. Boxes beyond route arc ``max_arc`` are left out."""
    new_ids = {}
    for box in donor.world.boxes:
        beyond = (
            max_arc is not None
            and box.kind == KIND_BOX
            and project_to_polyline(donor.route, box.center)[0] > max_arc
        )
        if box.kind in (KIND_BOX, KIND_ROBOT) and not beyond:
            new_ids[box.object_id] = target.world.add_box(
                box.center,
                box.half_size,
                box.yaw,
                box.top,
                kind=box.kind,
                appearance=box.appearance,
                base=box.base,
                ood=box.ood,
            )
    target.obstacle_ids = [new_ids[i] for i in donor.obstacle_ids if i in new_ids]
    if donor.dynamic is not None:
        target.dynamic = dataclasses.replace(
            donor.dynamic, object_id=new_ids[donor.dynamic.object_id], route=target.route
        )
    target.name = donor.name
    return target


def trial_layouts(
    spec: ScenarioSpec, obstacle_seed: int, max_obstacle_arc: float | None = None
) -> tuple[Layout, Layout]:
    """(obstacle-free building, test layout) of one trial; static boxes only up to route arc
    ``max_obstacle_arc`` (None: all)."""
    building = spec.building(obstacle_seed)
    test = free_layout(spec, building)
    if spec.obstacles or spec.dynamic:
        donor = _layout(
            spec,
            obstacle_seed if spec.fixed_geometry else building,
            obstacles=spec.obstacles and not spec.dynamic,
            dynamic=spec.dynamic,
        )
        if not np.allclose(donor.route, test.route) or abs(donor.width - test.width) > 1e-9:
            raise RuntimeError(
                f"{spec.name}: obstacle layout {obstacle_seed} has another geometry than the building {building}"
            )
        copy_obstacles(donor, test, max_obstacle_arc)
    return free_layout(spec, building), test


# --------------------------------------------------------------------------------------------
# Topomap recorded on an obstacle-free expert traversal


@dataclass
class RecordedTopomap:
    """The goal images of one corridor traversal and where they were taken."""

    topomap: navigation.Topomap
    node_poses: np.ndarray  # (N, 3) x, y, yaw of each node
    node_arcs: np.ndarray  # (N,) route arc length of each node [m]
    expert_steps: int  # 4 Hz steps of the expert from the start to the goal node
    expert_path: np.ndarray  # (T, 2) the traversal up to the goal node

    @property
    def goal_node(self) -> int:
        return len(self.node_poses) - 1

    @property
    def goal_xy(self) -> np.ndarray:
        return self.node_poses[-1, :2]


def node_indices(num_frames: int, every: int, arcs: np.ndarray, goal_at_m: float | None) -> list[int]:
    """Frames that become nodes: 0, k, 2k, ... and the last one; with ``goal_at_m`` the map ends
    at the first of them at least that far along the route (ViNT's ``--goal-node``)."""
    indices = list(range(0, num_frames, every))
    if indices[-1] != num_frames - 1:
        indices.append(num_frames - 1)
    if goal_at_m is not None:
        far = [i for i in indices if arcs[i] >= goal_at_m]
        indices = [i for i in indices if arcs[i] < goal_at_m] + far[:1]
    return indices


@functools.lru_cache(maxsize=16)
def _record(
    spec: ScenarioSpec,
    building_seed: int,
    robot: str,
    height: int,
    width: int,
    every: int,
    goal_at_m: float | None,
) -> RecordedTopomap:
    layout = free_layout(spec, building_seed)
    robot_spec = get_robot(robot)
    rollout = run_expert(layout, robot_spec, rng=0, render=False, randomize_start=False, steering_noise=0.0)
    if not rollout.reached_goal or rollout.collisions:
        raise RuntimeError(f"the expert did not traverse {spec.name} (building {building_seed}) cleanly")
    poses = np.column_stack([rollout.positions, rollout.yaws])
    arcs = np.array([project_to_polyline(layout.route, p)[0] for p in rollout.positions])
    indices = node_indices(len(poses), every, arcs, goal_at_m)
    renderer = Renderer(robot_spec.camera, height, width)
    images = [renderer.render(layout.world, poses[i]).rgb for i in indices]
    for image in images:
        image.setflags(write=False)  # shared by every trial through the cache
    return RecordedTopomap(
        topomap=navigation.Topomap(images),
        node_poses=poses[indices],
        node_arcs=arcs[indices],
        expert_steps=int(indices[-1]),
        expert_path=rollout.positions[: indices[-1] + 1].copy(),
    )


def record_topomap(
    spec: ScenarioSpec,
    building_seed: int,
    robot: str,
    *,
    height: int = 64,
    width: int = 85,
    every: int = TOPOMAP_EVERY,
    goal_at_m: float | None = None,
) -> RecordedTopomap:
    """Topomap of the obstacle-free building from the expert's noise-free traversal (cached: every
    trial in a building shares it, as the paper's trials share one graph per corridor)."""
    building = dataclasses.replace(spec, obstacles=False, dynamic=None)  # CY's dynamic trials share CY's map
    return _record(
        building,
        int(building_seed),
        get_robot(robot).name,
        int(height),
        int(width),
        int(every),
        None if goal_at_m is None else float(goal_at_m),
    )


# --------------------------------------------------------------------------------------------
# The task: one trial's simulation and metrics


@dataclass
class SimObservation:
    """What the robot senses at one step (``depth`` only feeds the CARE baseline)."""

    rgb: np.ndarray  # (H, W, 3) uint8
    traversable: np.ndarray  # (H, W) bool, exact
    depth: np.ndarray  # (H, W) float32, range along the ray [m]
    time: float  # s since the start of the trial
    step: int


@dataclass
class TaskSettings:
    height: int = schema.DEFAULT_IMAGE_SIZE[0]
    width: int = schema.DEFAULT_IMAGE_SIZE[1]
    topomap_every: int = TOPOMAP_EVERY
    goal_at_m: float | None = None
    success_radius: float = 0.75
    timeout_factor: float | None = 3.0  # x the expert's steps; None: no timeout (lerobot-eval's TimeLimit)
    stuck_seconds: float = 20.0
    stuck_progress_m: float = 0.2
    contact_model: str = "slide"
    randomize_start: bool = True


OBSTACLE_KINDS = (KIND_BOX, KIND_ROBOT)
MOVING_OBSTACLE_VIEW_FRACTION = 0.01
"""The moving obstacle "came within view" of a trial once it covered this share of a camera frame's
pixels (the paper's Table 2 asks whether the policy avoids it once it meets it; a trial that ended
before that never met it)."""


@dataclass
class EpisodeTrace:
    """Per-step record of a trial for metrics and plots.

    Contacts are attributed to what was touched, from the contact itself (the object ids the robot
    is in contact with after each step): a *collision* is an onset of contact with an obstacle (a
    box or the moving robot: the paper's collisions), a *wall contact* an onset of contact with a
    wall. Each has its own onset counter, so grinding along a wall while touching a box counts one of
    each."""

    poses: list[np.ndarray] = field(default_factory=list)  # (3,) before each step, then the final pose
    collision_points: list[np.ndarray] = field(default_factory=list)  # (2,) robot centre at each onset
    collision_kinds: list[str] = field(default_factory=list)  # "box" or "robot" (moving) per onset
    wall_contact_points: list[np.ndarray] = field(default_factory=list)  # (2,) per wall-contact onset
    obstacle_xy: list[np.ndarray] = field(default_factory=list)  # (2,) moving obstacle per step (dynamic)
    moving_obstacle_seen: bool = False  # the moving obstacle came within view (MOVING_OBSTACLE_VIEW_FRACTION)
    path_length: float = 0.0


_REFERENCE_LENGTHS: dict[tuple, float] = {}  # every method of a benchmark shares its trials' reference paths


class CorridorTask:
    """One trial at a time: reset with an obstacle seed, observe, step (v, w), end."""

    def __init__(
        self, spec: ScenarioSpec, robot: str | RobotSpec = "robomaster", settings: TaskSettings | None = None
    ):
        self.spec = spec
        self.robot_spec = get_robot(robot)
        self.settings = settings or TaskSettings()
        self.renderer = Renderer(self.robot_spec.camera, self.settings.height, self.settings.width)
        self.layout: Layout | None = None

    # ----- episode -----
    def reset(self, obstacle_seed: int, rng: np.random.Generator) -> None:
        s = self.settings
        self.obstacle_seed = int(obstacle_seed)
        self.building_seed = self.spec.building(obstacle_seed)
        self.recorded = record_topomap(
            self.spec,
            self.building_seed,
            self.robot_spec.name,
            height=s.height,
            width=s.width,
            every=s.topomap_every,
            goal_at_m=s.goal_at_m,
        )
        _, self.layout = trial_layouts(self.spec, obstacle_seed, self.max_obstacle_arc)
        start = (
            randomized_start(self.layout, self.robot_spec, rng)
            if s.randomize_start
            else self.layout.start_pose.copy()
        )
        self.robot = DiffDriveRobot(self.robot_spec, start, contact_model=s.contact_model)
        self.collisions = CollisionCounter()  # obstacles: boxes and the moving robot
        self.wall_contacts = CollisionCounter()
        self.moving_obstacle_collisions = CollisionCounter()
        self.trace = EpisodeTrace(poses=[self.robot.pose.copy()])
        if self.layout.dynamic is not None:
            self.layout.dynamic.reset(self.layout.world)
        self.steps = 0
        self.end_reason: str | None = None
        self.success = False
        self.progress = self.route_arc()
        self._mark_arc, self._mark_time = self.progress, 0.0
        self.max_steps = (
            None
            if s.timeout_factor is None
            else int(math.ceil(s.timeout_factor * self.recorded.expert_steps))
        )
        self._frame: tuple[int, Frame] | None = None

    @property
    def max_obstacle_arc(self) -> float | None:
        """A shortened route (``goal_at_m``) keeps its boxes at least ``GOAL_CLEARANCE_M`` before the
        goal node, as TE and CY keep their last metres free: the goal stays reachable and a box
        beside the goal node cannot turn an arrival into a miss."""
        if self.settings.goal_at_m is None:
            return None
        return float(self.recorded.node_arcs[-1]) - GOAL_CLEARANCE_M

    @property
    def time(self) -> float:
        return self.steps * DT

    @property
    def done(self) -> bool:
        return self.end_reason is not None

    @property
    def goal_xy(self) -> np.ndarray:
        return self.recorded.goal_xy

    def distance_to_goal(self) -> float:
        return float(np.linalg.norm(self.robot.pose[:2] - self.goal_xy))

    def reference_path_length(self) -> float:
        """SPL's L_i: the expert planner's path (clearance-weighted A*, smoothed) from this trial's start
        to the goal node around the static obstacles [m]; a moving obstacle is left out."""
        start = self.trace.poses[0]
        key = (
            self.spec,
            self.robot_spec.name,
            self.obstacle_seed,
            self.settings.goal_at_m,
            tuple(np.round(start, 6)),
        )
        if key not in _REFERENCE_LENGTHS:
            ignore = [self.layout.dynamic.object_id] if self.layout.dynamic is not None else []
            path = plan_path(self.layout.world, start[:2], self.goal_xy, self.robot_spec, ignore_ids=ignore)
            _REFERENCE_LENGTHS[key] = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        return _REFERENCE_LENGTHS[key]

    def route_arc(self) -> float:
        """Arc length [m] of the robot's projection on the route centreline."""
        return project_to_polyline(self.layout.route, self.robot.pose[:2])[0]

    def observe(self) -> SimObservation:
        """Move the dynamic obstacle to the current time, then render (once per step)."""
        if self._frame is None or self._frame[0] != self.steps:
            dynamic = self.layout.dynamic
            if dynamic is not None:
                xy, _ = dynamic.update(
                    self.layout.world, self.time, self.robot.pose, self.robot_spec.half_size
                )
                self.trace.obstacle_xy.append(np.asarray(xy).copy())
            self._frame = (self.steps, self.renderer.render(self.layout.world, self.robot.pose))
            if dynamic is not None and not self.trace.moving_obstacle_seen:
                ids = self._frame[1].object_id
                seen = np.count_nonzero(ids == dynamic.object_id) >= MOVING_OBSTACLE_VIEW_FRACTION * ids.size
                self.trace.moving_obstacle_seen = bool(seen)
        frame = self._frame[1]
        return SimObservation(
            frame.rgb.copy(), frame.traversable.copy(), frame.depth.copy(), self.time, self.steps
        )

    def step(self, v: float, w: float) -> float:
        """Drive (v, w) for one 0.25 s step; returns the route progress gained [m]."""
        if self.done:
            raise RuntimeError(f"the episode has ended ({self.end_reason}); reset first")
        self.observe()  # the obstacle must be where the camera saw it while the robot moves
        result = self.robot.step(self.layout.world, v, w, DT)
        self.steps += 1
        self._count_contacts(result.contact_ids, result.pose)
        self.trace.poses.append(result.pose.copy())
        self.trace.path_length += result.distance
        arc = self.route_arc()
        gained = max(arc - self.progress, 0.0)
        self.progress = max(self.progress, arc)
        self._check_end()
        return gained

    def _count_contacts(self, contact_ids: list[int], pose: np.ndarray) -> None:
        """Onsets of contact with obstacles, walls and the moving obstacle after one step."""
        kinds = set(self.layout.world.kind_of_ids(np.asarray(contact_ids, dtype=np.int64)).tolist())
        if self.collisions.update(bool(kinds.intersection(OBSTACLE_KINDS))):
            self.trace.collision_points.append(pose[:2].copy())
            self.trace.collision_kinds.append(KIND_NAMES[KIND_ROBOT if KIND_ROBOT in kinds else KIND_BOX])
        if self.wall_contacts.update(KIND_WALL in kinds):
            self.trace.wall_contact_points.append(pose[:2].copy())
        if self.moving_obstacle_collisions.update(KIND_ROBOT in kinds):
            self.trace.moving_obstacle_seen = True  # touching it is meeting it, seen or not

    def abort(self, reason: str) -> None:
        """End the trial as a failure of the method (e.g. ``policy_nan``), recorded as its end reason."""
        if not self.done:
            self.end_reason = reason

    def claim_goal(self) -> None:
        """The localization says the goal node is reached: the episode ends, a success only if the
        robot is really there."""
        if not self.done:
            self.success = self.distance_to_goal() <= self.settings.success_radius
            self.end_reason = "goal_node" if self.success else "false_arrival"

    def _check_end(self) -> None:
        s = self.settings
        if self.progress >= self._mark_arc + s.stuck_progress_m:
            self._mark_arc, self._mark_time = self.progress, self.time
        if self.time - self._mark_time >= s.stuck_seconds:
            self.end_reason = "stuck"
        elif self.max_steps is not None and self.steps >= self.max_steps:
            self.end_reason = "timeout"

    def metrics(self) -> dict:
        return {
            "is_success": bool(self.success),
            "collisions": int(self.collisions.count),
            "wall_contacts": int(self.wall_contacts.count),
            "moving_obstacle_collisions": int(self.moving_obstacle_collisions.count),
            "path_length": float(self.trace.path_length),
            "time": float(self.time),
            "progress": float(self.progress),
            "distance_to_goal": self.distance_to_goal(),
            "end_reason": self.end_reason or "",
        }


def privileged_subgoal(
    task: CorridorTask,
    closest_node: int,
    radius: int = navigation.DEFAULT_RADIUS,
    close_threshold: float = navigation.DEFAULT_CLOSE_THRESHOLD,
    metric_waypoint_spacing: float = METRIC_WAYPOINT_SPACING,
) -> tuple[int, int]:
    """(subgoal node, new localization) by ViNT's rule on the *true* temporal distances of the candidate
    window, instead of the policy's predicted ones: the route arc a node lies *ahead* of the robot in
    the policy's steps of ``metric_waypoint_spacing`` metres; a node behind the robot has none.

    Why only nodes ahead: a temporal distance is the number of steps from the robot's view to the
    node's, and ViNT's distance head learns it only for goals ahead (``max_goal_behind`` 0). Counting
    ``|arc gap|`` instead lets the node just behind the robot be the nearest, and since topomap nodes
    lie closer than the close threshold (0.3 m apart, 0.6 m threshold at 0.2 m per step) the followed
    node is then the one just ahead, a goal image 1-2 steps away from the current view, nearer than
    any a distance head reads as nearest. Once every candidate is behind the robot, the window's last
    node is followed and localized.

    One change to the rule, at the goal: ViNT localizes at the goal node (which claims it) once the
    node *before* it is within the close threshold, up to one node spacing + ``close_threshold`` steps
    early. At 0.05 m per step and nodes 0.3 m apart that is 0.45 m, inside the 0.75 m success radius;
    at 0.2 m per step (1 Hz data) and nodes 1 m apart it is 1.6 m, so a policy that drives the route
    perfectly would end in a ``false_arrival``. With the true distances known, the goal is claimed once
    the goal node itself is within the close threshold (on either side of the robot); until then it
    stays the followed subgoal."""
    goal = task.recorded.goal_node
    nodes = navigation.candidate_window(closest_node, radius, goal)
    gaps = (task.recorded.node_arcs[nodes.start : nodes.stop] - task.route_arc()) / metric_waypoint_spacing
    distances = np.where(gaps >= 0.0, gaps, np.inf)
    if np.isinf(distances).all():
        followed = localized = nodes.stop - 1
    else:
        followed, localized = navigation.chosen_candidate(distances, close_threshold)
        followed, localized = nodes.start + followed, min(nodes.start + localized, goal)
    if localized == goal and abs(gaps[goal - nodes.start]) > close_threshold:
        localized = goal - 1
    return followed, localized


def trial_seed(seed: int, env: str, trial: int, stream: int) -> int:
    """Independent seeds per (benchmark seed, env label, trial, stream) that every method shares:
    stream 0 the trial's obstacle seed, stream 1 its start-pose seed."""
    key = zlib.crc32(env.encode())
    return int(np.random.SeedSequence([seed, key, trial, stream]).generate_state(1)[0] & 0x7FFFFFFF)


# --------------------------------------------------------------------------------------------
# The gymnasium env


def waypoint_command(
    action: np.ndarray, waypoint_index: int = navigation.DEFAULT_WAYPOINT_INDEX, spec: RobotSpec | None = None
) -> tuple[float, float]:
    """Flattened (20,) metric waypoints -> (v, w) by ViNT's PD controller on waypoint ``waypoint_index``."""
    waypoints = np.asarray(action, dtype=np.float64).reshape(schema.HORIZON, schema.WAYPOINT_DIM)
    waypoint = waypoints[waypoint_index]
    if not np.isfinite(waypoint).all():
        raise ValueError(
            f"the policy's action has non-finite waypoints ({np.round(waypoints, 3).tolist()}): a broken checkpoint "
            "(NaN weights or inputs)? A stuck robot would hide it, so the episode stops here"
        )
    max_v = spec.max_linear_speed if spec else navigation.DEFAULT_MAX_V
    max_w = spec.max_angular_speed if spec else navigation.DEFAULT_MAX_W
    return navigation.pd_controller(waypoint, dt=DT, max_v=max_v, max_w=max_w)


def side_by_side(*images: np.ndarray, scale: int = 2, gap: int = 2) -> np.ndarray:
    """Images of one height next to each other, upscaled, padded to even sides (video encoders
    need yuv420p-friendly sizes)."""
    spacer = np.full((images[0].shape[0], gap, 3), 255, np.uint8)
    parts = [images[0]]
    for image in images[1:]:
        parts += [spacer, image]
    row = np.concatenate(parts, axis=1).repeat(scale, axis=0).repeat(scale, axis=1)
    pad_h, pad_w = row.shape[0] % 2, row.shape[1] % 2
    return np.pad(row, ((0, pad_h), (0, pad_w), (0, 0)), constant_values=255)


class SaferNavCorridorEnv(gym.Env):
    """A SAFER-Nav corridor trial as a gymnasium env (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / DT))}

    def __init__(
        self,
        layout: str = "te",
        robot: str = "robomaster",
        obstacles: bool = True,
        dynamic: str | None = None,
        building_seed: int | None = None,
        layout_kwargs: dict | None = None,
        image_height: int = schema.DEFAULT_IMAGE_SIZE[0],
        image_width: int = schema.DEFAULT_IMAGE_SIZE[1],
        topomap_every: int = TOPOMAP_EVERY,
        goal_at_m: float | None = None,
        radius: int | None = None,
        close_threshold: float | None = None,
        waypoint_index: int | None = None,
        timeout_factor: float | None = 3.0,
        stuck_seconds: float = 20.0,
        success_radius: float = 0.75,
        render_mode: str | None = None,
        metric_waypoint_spacing: float | None = METRIC_WAYPOINT_SPACING,
        benchmark_seed: int | None = None,
    ) -> None:
        metric_waypoint_spacing = (
            METRIC_WAYPOINT_SPACING if metric_waypoint_spacing is None else metric_waypoint_spacing
        )
        if metric_waypoint_spacing <= 0:
            raise ValueError(f"metric_waypoint_spacing must be > 0 m, got {metric_waypoint_spacing}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.render_mode = render_mode
        kwargs = tuple(
            sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in (layout_kwargs or {}).items())
        )
        spec = ScenarioSpec(layout.lower(), bool(obstacles), dynamic or None, building_seed, kwargs)
        settings = TaskSettings(
            height=image_height,
            width=image_width,
            topomap_every=topomap_every,
            goal_at_m=goal_at_m,
            success_radius=success_radius,
            timeout_factor=timeout_factor,
            stuck_seconds=stuck_seconds,
        )
        self.sim = CorridorTask(spec, robot, settings)
        driving = navigation.driving_settings(None, waypoint_index, radius, close_threshold)
        self.radius, self.close_threshold, self.waypoint_index = (
            driving.radius,
            driving.close_threshold,
            driving.waypoint_index,
        )
        # The privileged localization counts route distances in the policy's steps (its training data's
        # spacing), as the benchmark's adapter does; the env cannot read it from the policy.
        self.metric_waypoint_spacing = float(metric_waypoint_spacing)
        # With a benchmark seed, reset(seed=k) runs trial k of `safernav-sim benchmark --seed
        # benchmark_seed` (its obstacle layout and start pose), so lerobot-eval --seed=0 repeats its trials.
        self.benchmark_seed = None if benchmark_seed is None else int(benchmark_seed)
        # lerobot-eval passes these to the policy as the language task (ours ignore it)
        self.task = self.task_description = schema.DEFAULT_TASK
        image = spaces.Box(0, 255, (image_height, image_width, 3), np.uint8)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Dict({"image": image, "mask": image, "goal_image": image}),
                "agent_pos": spaces.Box(
                    np.array([-50.0, -50.0, -np.pi], np.float32), np.array([50.0, 50.0, np.pi], np.float32)
                ),
            }
        )
        self.action_space = spaces.Box(
            -ACTION_LIMIT_M, ACTION_LIMIT_M, (schema.HORIZON * schema.WAYPOINT_DIM,), np.float32
        )
        self._closest = 0
        self._subgoal = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        obstacle_seed, start_rng = options.get("obstacle_seed"), self.np_random
        if obstacle_seed is None and self.benchmark_seed is not None and seed is not None:
            label = self.sim.spec.name
            obstacle_seed = trial_seed(self.benchmark_seed, label, int(seed), 0)
            start_rng = np.random.default_rng(trial_seed(self.benchmark_seed, label, int(seed), 1))
        if obstacle_seed is None:
            obstacle_seed = int(self.np_random.integers(0, 2**31 - 1))
        self.sim.reset(int(obstacle_seed), start_rng)
        self._closest = 0
        self._subgoal, self._closest = privileged_subgoal(
            self.sim, 0, self.radius, self.close_threshold, self.metric_waypoint_spacing
        )
        return self._observation(), self._info()

    def step(self, action):
        v, w = waypoint_command(action, self.waypoint_index, self.sim.robot_spec)
        reward = self.sim.step(v, w)
        self._subgoal, self._closest = privileged_subgoal(
            self.sim, self._closest, self.radius, self.close_threshold, self.metric_waypoint_spacing
        )
        if self._closest == self.sim.recorded.goal_node:
            self.sim.claim_goal()
        terminated = self.sim.end_reason in ("goal_node", "false_arrival", "stuck")
        truncated = self.sim.end_reason == "timeout"
        return self._observation(), float(reward), bool(terminated), bool(truncated), self._info()

    def _observation(self) -> dict:
        sensed = self.sim.observe()
        goal = np.array(self.sim.recorded.topomap[self._subgoal])
        pose = np.clip(
            self.sim.robot.pose,
            self.observation_space["agent_pos"].low,
            self.observation_space["agent_pos"].high,
        )
        return {
            "pixels": {
                "image": sensed.rgb,
                "mask": schema.mask_to_image(sensed.traversable),
                "goal_image": goal,
            },
            "agent_pos": pose.astype(np.float32),
        }

    def _info(self) -> dict:
        return {**self.sim.metrics(), "closest_node": int(self._closest), "subgoal_node": int(self._subgoal)}

    def render(self):
        """Camera | mask | subgoal image, 2x upscaled."""
        if self.render_mode != "rgb_array" or self.sim.layout is None:
            return None
        sensed = self.sim.observe()
        return side_by_side(
            sensed.rgb, schema.mask_to_image(sensed.traversable), self.sim.recorded.topomap[self._subgoal]
        )


def register_env() -> None:
    """Register :data:`GYM_ID` once (importing this module does it). The registration itself is
    ``env_config.register_gym_env``: that light module is what LeRobot's vector-env worker processes
    import (they unpickle the env config), so the id must not depend on importing this one."""
    from lerobot_safernav.envs.configs import ENTRY_POINT, register_gym_env
    from lerobot_safernav.envs.configs import GYM_ID as REGISTERED_ID

    assert REGISTERED_ID == GYM_ID and f"{__name__}:SaferNavCorridorEnv" == ENTRY_POINT, (
        REGISTERED_ID,
        ENTRY_POINT,
    )
    register_gym_env()


register_env()
