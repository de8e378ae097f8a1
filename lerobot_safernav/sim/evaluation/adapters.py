"""What drives the robot in a closed-loop trial: one adapter per compared method.

An adapter sees the robot's :class:`~.env.SimObservation` each 4 Hz step and returns a
:class:`Decision` (velocity command, localization, whether it claims the goal node).

* :class:`PolicyAdapter`: a ``safernav``, ``vint`` or ``nomad`` checkpoint driven by the deployment runtime
  (``lerobot_safernav.deploy.navigator.Navigator``), so the simulator runs exactly what a robot runs: a
  decision every 4 Hz step on a context of frames 1/fps apart (the policy's training spacing),
  per-frame encoder caching and one batch over the candidate nodes (and over concurrent trials,
  :func:`act_batched`),
  SAFER-Nav's blending with hysteresis, ViNT's localization (radius 4, close threshold 3, waypoint
  2) and PD controller at 0.2 m/s / 0.8 rad/s. SAFER-Nav receives the simulator's exact masks (the
  paper's OneFormer masks are not modelled), or, given a ``segmenter`` (e.g. a distilled floor
  segmenter), the navigator segments each rendered frame itself, as on a robot. The paper's two ablations are ``safernav`` checkpoints
  trained with ``use_seg_only_branch=False`` (direct path only: no seg-only action, no blending)
  or ``use_direct_path=False`` (seg-only branch only); the adapter needs nothing special for them.
* :class:`CareAdapter`: the same, with CARE's APF rotation of the followed trajectory from the
  simulator's depth before the PD controller (``care.py``), or, given a ``depth_model`` (e.g. a
  distilled monocular depth network, ``segmentation.depth_net``), from that network's depth of the
  rendered frame: the camera-only setting, as CARE estimates depth on a robot.
  With ``privileged=True`` the subgoal comes from the true route position instead (ViNT's rule on
  the true distances, ``env.privileged_subgoal``: what the env gives ``lerobot-eval``), which
  separates the action path from the distance head (``--localization privileged``).
* :class:`OracleAdapter` (privileged): A* on the true map with the obstacles + pure pursuit,
  localization from the true route position. An upper bound and a check of the harness.
* :class:`RouteFollowerAdapter` (privileged, blind): pure pursuit along the recorded obstacle-free
  traversal, i.e. the topomap's route with perfect localization and no obstacle awareness.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from lerobot_safernav.deploy import navigation
from lerobot_safernav.sim.env import DT, CorridorTask, SimObservation, privileged_subgoal
from lerobot_safernav.sim.world.expert import PurePursuit, ReplanningTracker

from .care import CARE_PARAMS, CareParams, care_correct


@dataclass
class Decision:
    """One step's choice. ``waypoint``/``chunk`` are metric, robot frame; None for scripted adapters."""

    v: float
    w: float
    closest_node: int
    reached_goal: bool = False
    waypoint: np.ndarray | None = None
    chunk: np.ndarray | None = None  # (5, 4) waypoints actually followed (after any correction)
    gamma: float | None = None  # SAFER-Nav's blend weight
    correction: float | None = None  # CARE's rotation [rad]
    distances: np.ndarray | None = None  # predicted temporal distances of the candidate nodes
    failure: str | None = None  # the method cannot go on (e.g. "policy_nan"): the runner ends the trial


class Adapter:
    """Base class: ``reset`` at the start of a trial, ``act`` once per step."""

    name = "adapter"

    def reset(self, task: CorridorTask) -> None:
        self.task = task

    def act(self, obs: SimObservation) -> Decision:
        raise NotImplementedError


@dataclass
class LocalizationSettings:
    """How the policies are driven; None: each policy's own config (``navigation.driving_settings``)."""

    radius: int | None = None
    close_threshold: float | None = None
    waypoint_index: int | None = None
    encoder_backend: str = "channels_last"  # deploy.encoder_cache: same outputs as "eager", faster on CPUs
    encoder_dtype: str = "float32"  # "bfloat16": the encoders under bf16 autocast (deploy.encoder_cache)


class PolicyAdapter(Adapter):
    """A ``safernav``, ``vint`` or ``nomad`` policy through ``deploy.Navigator`` over the trial's topomap.

    ``privileged``: the subgoal comes from the true route position (ViNT's rule on the true
    distances, :func:`~.env.privileged_subgoal`: the env's protocol under ``lerobot-eval``) and the
    navigator follows that node's waypoints; this separates the action path from the distance head
    (``--localization privileged``). Otherwise the navigator localizes by the policy's distances."""

    def __init__(
        self,
        policy,
        name: str,
        settings: LocalizationSettings | None = None,
        *,
        privileged: bool = False,
        segmenter=None,
    ):
        from lerobot_safernav.deploy.commands import NavigatorConfig

        self.policy = policy.eval()
        self.name = name
        # None: the simulator's exact masks; a Segmenter: the navigator segments each frame itself
        self.segmenter = segmenter
        self.settings = settings or LocalizationSettings()
        self.privileged = privileged
        # The simulator steps at 4 Hz: one decision per step; the context keeps the policy's own
        # frame spacing (1/fps: 0.25 s for 4 Hz data, 1 s for the 0.2 m-per-step study data).
        self.navigator_config = NavigatorConfig(
            waypoint_index=self.settings.waypoint_index,
            close_threshold=self.settings.close_threshold,
            radius=self.settings.radius,
            encoder_backend=self.settings.encoder_backend,
            encoder_dtype=self.settings.encoder_dtype,
            decision_rate_hz=1.0 / DT,
        )
        self.navigator = None
        self._topomap_id = None
        self.closest = 0
        self.subgoal: int | None = None

    def reset(self, task: CorridorTask) -> None:
        from lerobot_safernav.deploy.navigator import Navigator

        super().reset(task)
        topomap = task.recorded.topomap
        if self.navigator is None or self._topomap_id != id(topomap):
            # building the navigator preprocesses the goal images once per topomap
            self.navigator = Navigator(self.policy, topomap, self.segmenter, config=self.navigator_config)
            self._topomap_id = id(topomap)
        self.navigator.reset()
        self.closest, self.subgoal = 0, None

    def mask_of(self, obs: SimObservation):
        if self.segmenter is not None or not self.policy.config.uses_masks:
            return None
        return obs.traversable

    def localize(self) -> Decision | None:
        """Privileged mode: the subgoal and localization from the true position, and the goal claim
        (a Decision) once the localization is the goal node. None otherwise."""
        if not self.privileged:
            return None
        s = self.navigator.config  # the settings resolved against the policy's config
        self.subgoal, self.closest = privileged_subgoal(
            self.task, self.closest, s.radius, s.close_threshold, self.policy.config.metric_waypoint_spacing
        )
        return (
            Decision(0.0, 0.0, self.closest, True) if self.closest == self.task.recorded.goal_node else None
        )

    def act(self, obs: SimObservation) -> Decision:
        return act_batched([self], [obs])[0]

    def decision_from(self, cmd, obs: SimObservation) -> Decision:
        """The step's decision from the navigator's command (CARE corrects it first)."""
        return Decision(
            cmd.v,
            cmd.w,
            self.closest if self.privileged else cmd.closest_node,
            cmd.reached_goal,
            cmd.waypoint,
            cmd.chunk,
            cmd.gamma,
            None,
            cmd.distances,
            failure=failure_of(cmd),
        )


def failure_of(cmd) -> str | None:
    """A navigator stop that ends a simulated trial: non-finite policy outputs."""
    from lerobot_safernav.deploy.commands import POLICY_NAN

    return POLICY_NAN if cmd.stopped_reason == POLICY_NAN else None


def act_batched(adapters: list[Adapter], observations: list[SimObservation]) -> list[Decision]:
    """``adapter.act(obs)`` for each pair, with the navigators of adapters that drive the same policy
    stepped together (``deploy.step_navigators``: one network batch for all their trials)."""
    from lerobot_safernav.deploy.navigator import step_navigators

    decisions: list[Decision | None] = [None] * len(adapters)
    groups: dict[int, list[int]] = {}
    for i, adapter in enumerate(adapters):
        if not isinstance(adapter, PolicyAdapter):
            decisions[i] = adapter.act(observations[i])
        elif (claim := adapter.localize()) is not None:
            decisions[i] = claim
        else:
            groups.setdefault(id(adapter.policy), []).append(i)
    for members in groups.values():
        obs = [observations[i] for i in members]
        commands = step_navigators(
            [adapters[i].navigator for i in members],
            [o.rgb for o in obs],
            [o.time for o in obs],
            [adapters[i].mask_of(o) for i, o in zip(members, obs)],
            subgoals=[adapters[i].subgoal for i in members],
        )
        for i, cmd, o in zip(members, commands, obs):
            decisions[i] = adapters[i].decision_from(cmd, o)
    return decisions


def pd_command(waypoint: np.ndarray, task: CorridorTask) -> tuple[float, float]:
    spec = task.robot_spec
    return navigation.pd_controller(
        waypoint, dt=DT, max_v=spec.max_linear_speed, max_w=spec.max_angular_speed
    )


def care_waypoints(
    chunk: np.ndarray, depth: np.ndarray, task: CorridorTask, params: CareParams
) -> tuple[np.ndarray, float]:
    """CARE's rotation of a (5, 4) metric chunk from this step's (H, W) range image: (corrected chunk, angle)."""
    corrected, angle, _ = care_correct(chunk, depth, task.robot_spec.camera, params)
    return corrected, angle


def closest_in_bearing(waypoints: np.ndarray, previous: np.ndarray | None) -> int:
    """Index of the (S, >=2) waypoint whose bearing from the robot is closest to ``previous``'s, 0
    without one (CARE's ``_select_closest_traj_angle`` over NoMaD's samples)."""
    if previous is None:
        return 0
    bearing = np.arctan2(waypoints[:, 1], waypoints[:, 0])
    turn = np.angle(np.exp(1j * (bearing - np.arctan2(previous[1], previous[0]))))
    return int(np.argmin(np.abs(turn)))


class CareAdapter(PolicyAdapter):
    """ViNT or NoMaD (or any policy) + CARE's repulsive rotation of the followed waypoints. With
    sampled trajectories (NoMaD) CARE rotates each and follows the one whose waypoint turns least from
    the previously followed one, as CARE's navigate_care.py does for NoMaD.

    ``depth_model``: None, CARE reads the simulator's exact range image (``obs.depth``); else an object
    with ``depth_maps(frames) -> [range image]`` (``segmentation.depth_net.DistilledDepth``) whose
    estimate from the rendered frame CARE reads instead."""

    def __init__(
        self,
        policy,
        name: str,
        robot: str,
        settings: LocalizationSettings | None = None,
        params: CareParams | None = None,
        *,
        privileged: bool = False,
        depth_model=None,
    ):
        super().__init__(policy, name, settings, privileged=privileged)
        self.params = params or CARE_PARAMS[robot]
        self.depth_model = depth_model
        self.previous_waypoint: np.ndarray | None = None

    def depth_of(self, obs: SimObservation) -> np.ndarray:
        """The (H, W) range image CARE reads this step: exact, or the depth model's from ``obs.rgb``."""
        if self.depth_model is None:
            return obs.depth
        return self.depth_model.depth_maps([obs.rgb])[0]

    def reset(self, task: CorridorTask) -> None:
        super().reset(task)
        self.previous_waypoint = None

    def decision_from(self, cmd, obs: SimObservation) -> Decision:
        decision = super().decision_from(cmd, obs)
        if cmd.stopped or cmd.chunk is None:
            return decision
        index = self.navigator.config.waypoint_index
        depth = self.depth_of(obs)  # once per step, shared by NoMaD's samples
        if cmd.samples is not None:
            corrected = [care_waypoints(sample, depth, self.task, self.params) for sample in cmd.samples]
            pick = closest_in_bearing(np.stack([c[index] for c, _ in corrected]), self.previous_waypoint)
            chunk, angle = corrected[pick]
        else:
            chunk, angle = care_waypoints(cmd.chunk, depth, self.task, self.params)
        waypoint = chunk[index]
        self.previous_waypoint = waypoint
        v, w = pd_command(waypoint, self.task)
        return dataclasses.replace(decision, v=v, w=w, waypoint=waypoint, chunk=chunk, correction=angle)


class _PrivilegedAdapter(Adapter):
    """Scripted adapters: true localization along the route, goal claimed at the goal node."""

    def reset(self, task: CorridorTask) -> None:
        super().reset(task)
        self.closest = 0

    def localize(self) -> bool:
        _, self.closest = privileged_subgoal(self.task, self.closest)
        return self.closest == self.task.recorded.goal_node

    def decide(self, v: float, w: float) -> Decision:
        reached = self.localize()
        return Decision(0.0, 0.0, self.closest, True) if reached else Decision(v, w, self.closest)


class RouteFollowerAdapter(_PrivilegedAdapter):
    """Pure pursuit on the obstacle-free traversal: what following the topomap perfectly, blind to
    the obstacles, does."""

    name = "route"

    def reset(self, task: CorridorTask) -> None:
        super().reset(task)
        self.tracker = PurePursuit(task.recorded.expert_path, task.robot_spec)

    def act(self, obs: SimObservation) -> Decision:
        return self.decide(*self.tracker.command(self.task.robot.pose))


class OracleAdapter(_PrivilegedAdapter):
    """A* + pure pursuit on the true map (static obstacles; a moving one is added where it is now,
    re-planned when it has moved 10 cm within 2.5 m, waiting while it blocks the way: the expert's
    :class:`~.expert.ReplanningTracker`)."""

    name = "oracle"

    def reset(self, task: CorridorTask) -> None:
        super().reset(task)
        self.planner = ReplanningTracker.on_layout(
            task.layout, task.robot_spec, task.robot.pose[:2], task.goal_xy
        )

    def act(self, obs: SimObservation) -> Decision:
        dynamic = self.task.layout.dynamic
        if dynamic is not None:
            self.planner.observe(self.task.layout.world.box(dynamic.object_id), self.task.robot.pose[:2])
        return self.decide(*self.planner.command(self.task.robot.pose))


def load_policy(path: str, device: str = "cpu"):
    """A checkpoint of any of the package's policies (folder or Hub id) in eval mode on ``device``, and its
    preprocessor (on ``device`` too)."""
    from lerobot_safernav.checkpoints.check_checkpoint import load_policy as load_checkpoint

    policy, preprocessor, _ = load_checkpoint(path, device=device)
    return policy, preprocessor
