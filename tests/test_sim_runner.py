"""Closed-loop runs: ViNT's topomap localization through the deployment Navigator, the scripted
references, the end conditions, CARE's correction and the policy adapters."""

import numpy as np
import pytest
import torch
from image_match_policy import ImageMatchPolicy, calibrated_scale

from lerobot_safernav.policies.modeling_navigation import NavigationOutput
from lerobot_safernav.sim.env import CorridorTask, ScenarioSpec, TaskSettings
from lerobot_safernav.sim.evaluation.adapters import (
    Adapter,
    CareAdapter,
    Decision,
    LocalizationSettings,
    OracleAdapter,
    PolicyAdapter,
    RouteFollowerAdapter,
)
from lerobot_safernav.sim.evaluation.care import (
    CARE_PARAMS,
    care_correct,
    correction_angle,
    obstacle_points,
    rotate_waypoints,
)
from lerobot_safernav.sim.evaluation.runner import run_episode
from lerobot_safernav.sim.world.camera import get_robot
from lerobot_safernav.sim.world.geometry import project_to_polyline
from lerobot_safernav.sim.world.layouts import make_layout
from lerobot_safernav.sim.world.render import Renderer
from lerobot_safernav.sim.world.scene import KIND_BOX, Appearance

STRAIGHT = ScenarioSpec(
    "random", obstacles=False, layout_kwargs=(("length_range", (6.0, 6.0)), ("max_turns", 0))
)


@pytest.fixture
def one_thread():
    """A single torch thread: on a busy 2-core machine two threads contend and run ~5x slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_topomap_localization_picks_the_right_node_on_a_straight_corridor():
    task = CorridorTask(STRAIGHT, "robomaster", TaskSettings(randomize_start=False))
    task.reset(11, np.random.default_rng(0))
    policy = ImageMatchPolicy(calibrated_scale(task.recorded.topomap))
    adapter = PolicyAdapter(
        policy, "image-match", LocalizationSettings(encoder_backend="eager")
    )  # its own split API
    result = run_episode(task, adapter, obstacle_seed=11, start_seed=0)
    assert result.success and result.end_reason == "goal_node" and result.collisions == 0
    arcs = task.recorded.node_arcs
    seen_from = result.trajectory[: len(result.closest_nodes)]  # the pose at each decision
    true_nearest = np.array(
        [np.argmin(np.abs(arcs - project_to_polyline(task.layout.route, pose[:2])[0])) for pose in seen_from]
    )
    # ViNT localizes at the nearest node, or at the next one once the nearest is within 3 steps;
    # an image-difference distance is right most of the time and never far off
    offset = result.closest_nodes - true_nearest
    assert np.mean((offset == 0) | (offset == 1)) >= 0.75  # (0.82 measured)
    assert np.all(np.abs(offset) <= 2)
    assert result.closest_nodes[-1] == task.recorded.goal_node == len(arcs) - 1 == 20  # 6 m / 0.3 m
    assert result.distance_to_goal < 0.5 and result.time == pytest.approx(result.steps * 0.25)


def test_oracle_avoids_the_boxes_that_stop_the_blind_route_follower():
    task = CorridorTask(ScenarioSpec("te"), "robomaster", TaskSettings(goal_at_m=8.0))  # boxes up to 6.5 m
    oracle = run_episode(task, OracleAdapter(), obstacle_seed=5, start_seed=1)
    blind = run_episode(task, RouteFollowerAdapter(), obstacle_seed=5, start_seed=1)
    assert oracle.success and oracle.collisions == 0 and oracle.end_reason == "goal_node"
    assert oracle.path_length == pytest.approx(oracle.steps * 0.05, rel=0.1)  # at about 0.2 m/s all the way
    assert not blind.success and blind.collisions >= 1 and blind.end_reason == "stuck"
    assert len(blind.collision_points) == blind.collisions
    assert np.array_equal(oracle.trajectory[0], blind.trajectory[0])  # paired trials: same start pose


class Spin(Adapter):
    name = "spin"

    def act(self, obs):
        return Decision(0.0, 0.8, 0)


class ClaimAtOnce(Adapter):
    name = "claim"

    def act(self, obs):
        return Decision(0.0, 0.0, 0, reached_goal=True)


def test_episodes_end_stuck_at_timeout_or_on_a_false_goal_claim():
    stuck = run_episode(
        CorridorTask(STRAIGHT, "robomaster", TaskSettings(stuck_seconds=5.0)),
        Spin(),
        obstacle_seed=11,
        start_seed=0,
    )
    assert (
        stuck.end_reason == "stuck"
        and stuck.time == pytest.approx(5.0)
        and stuck.path_length == 0.0
        and not stuck.success
    )
    short = TaskSettings(timeout_factor=0.1, stuck_seconds=100.0)
    task = CorridorTask(STRAIGHT, "robomaster", short)
    timeout = run_episode(task, Spin(), obstacle_seed=11, start_seed=0)
    assert timeout.end_reason == "timeout" and timeout.steps == int(np.ceil(0.1 * task.recorded.expert_steps))
    claim = run_episode(CorridorTask(STRAIGHT, "robomaster"), ClaimAtOnce(), obstacle_seed=11, start_seed=0)
    assert claim.end_reason == "false_arrival" and claim.steps == 0 and not claim.success


def box_ahead_depth(robot="robomaster", lateral=0.2, distance=0.8):
    """Depth image of an obstacle-free corridor with one 0.2 m box ``distance`` ahead of the robot
    centre and ``lateral`` to the left."""
    layout = make_layout("random", 3, obstacles=False, length_range=(6.0, 6.0), max_turns=0)
    x, y, _ = layout.start_pose
    layout.world.add_box(
        (x + distance + 0.1, y + lateral),
        (0.1, 0.1),
        0.0,
        0.4,
        kind=KIND_BOX,
        appearance=Appearance((0.8, 0.2, 0.2)),
    )
    spec = get_robot(robot)
    return Renderer(spec.camera, 64, 85).render(layout.world, layout.start_pose).depth, spec


def test_care_obstacle_points_come_from_the_box_only():
    depth, spec = box_ahead_depth()
    points = obstacle_points(depth, spec.camera, CARE_PARAMS["robomaster"])
    assert len(points) >= 4
    # box face 0.8 m from the robot centre, camera 0.07 m ahead of it, robomaster's margin -0.1 m
    assert points[:, 0].min() == pytest.approx(0.8 - 0.07 + 0.1, abs=0.01)
    assert np.all((points[:, 1] >= 0.1 - 0.02) & (points[:, 1] <= 0.3 + 0.02))  # no floor, no walls
    far, _ = box_ahead_depth(distance=3.0)
    assert len(obstacle_points(far, spec.camera, CARE_PARAMS["robomaster"])) == 0  # beyond the 1 m threshold


def test_care_rotates_the_trajectory_away_clipped_to_45_degrees():
    straight = np.array([[0.05 * k, 0.0, 1.0, 0.0] for k in range(1, 6)])
    depth, spec = box_ahead_depth(lateral=0.2)
    corrected, angle, count = care_correct(straight, depth, spec.camera, CARE_PARAMS["robomaster"])
    assert count > 0 and angle == pytest.approx(-np.pi / 4)  # obstacle ahead-left: turn right, at the clip
    assert corrected[2, :2] == pytest.approx([0.15 / np.sqrt(2), -0.15 / np.sqrt(2)])
    assert np.arctan2(corrected[2, 3], corrected[2, 2]) == pytest.approx(-np.pi / 4)
    assert correction_angle(straight, np.array([[3.0, 0.0]])) == 0.0  # out of the 1 m influence range
    side = correction_angle(straight, np.array([[0.15, 0.3]]))  # beside waypoint 2, to the left
    assert -np.pi / 4 <= side < 0.0
    assert rotate_waypoints(straight, 0.0) == pytest.approx(straight)


def test_care_uses_each_robots_published_parameters():
    assert (
        CARE_PARAMS["robomaster"].safety_margin == -0.1
        and CARE_PARAMS["robomaster"].proximity_threshold == 1.0
    )
    assert (
        CARE_PARAMS["turtlebot4"].safety_margin == 0.2
        and CARE_PARAMS["turtlebot4"].proximity_threshold == 1.2
    )
    assert CARE_PARAMS["locobot"].safety_margin == 0.05 and CARE_PARAMS["locobot"].proximity_threshold == 1.0


def test_safernav_blends_and_care_corrects_in_closed_loop(one_thread):
    from lerobot_safernav.testing.random_policy import random_policy

    settings = TaskSettings(goal_at_m=3.0, timeout_factor=0.05)  # 3 steps
    safernav = random_policy("safernav", metric_waypoint_spacing=0.05)
    safernav = run_episode(
        CorridorTask(ScenarioSpec("te"), "robomaster", settings),
        PolicyAdapter(safernav, "safernav"),
        obstacle_seed=0,
        start_seed=0,
    )
    assert 1 <= len(safernav.gammas) <= 3 and np.all((safernav.gammas >= 0) & (safernav.gammas <= 0.3))
    vint = random_policy("vint", metric_waypoint_spacing=0.05)
    care = run_episode(
        CorridorTask(ScenarioSpec("te"), "robomaster", settings),
        CareAdapter(vint, "vint+care", "robomaster"),
        obstacle_seed=0,
        start_seed=0,
    )
    assert len(care.corrections) >= 1 and np.all(
        np.abs(care.corrections[~np.isnan(care.corrections)]) <= np.pi / 4 + 1e-9
    )
    assert np.all(np.isnan(care.gammas))  # vint: no blending


def test_privileged_runner_mode_drives_exactly_like_lerobot_eval_in_the_env(one_thread):
    """``--localization privileged`` is the env's protocol: the same policy gives the same path
    through gym steps (LeRobot's observation mapping + env and policy processors, the policy's full
    forward) and the runner (the Navigator's incremental encoding, following the privileged subgoal)."""
    from lerobot.envs.utils import preprocess_observation

    from lerobot_safernav.envs.configs import SaferNavCorridorEnvConfig
    from lerobot_safernav.policies.processor_navigation import make_navigation_pre_post_processors
    from lerobot_safernav.sim.env import SaferNavCorridorEnv
    from lerobot_safernav.testing.random_policy import random_policy

    policy = random_policy("vint", metric_waypoint_spacing=0.05)
    pre, _ = make_navigation_pre_post_processors(policy.config)
    env_pre, _ = SaferNavCorridorEnvConfig().get_env_processors()
    env = SaferNavCorridorEnv(layout="te", goal_at_m=3.0, timeout_factor=0.1)
    obs, _ = env.reset(seed=0, options={"obstacle_seed": 5})
    policy.reset()
    done = False
    while not done:
        with torch.no_grad():
            action = policy.select_action(pre(env_pre(preprocess_observation(obs))))
        obs, _, terminated, truncated, info = env.step(action[0].numpy())
        done = terminated or truncated
    task = CorridorTask(ScenarioSpec("te"), "robomaster", TaskSettings(goal_at_m=3.0, timeout_factor=0.1))
    result = run_episode(task, PolicyAdapter(policy, "vint", privileged=True), obstacle_seed=5, start_seed=0)
    assert result.end_reason == info["end_reason"] and result.steps == env.sim.steps >= 1
    assert (
        result.path_length > 0.1 or np.ptp(result.trajectory[:, 2]) > 0.1
    )  # the robot moved: not a vacuous match
    # two computations of the same network (full forward vs incremental encoding, 1e-5 apart)
    assert np.allclose(result.trajectory, np.array(env.sim.trace.poses), atol=1e-4)


def test_batched_trials_equal_separate_runs(one_thread):
    """run_episodes steps several trials in lockstep with one network batch per step; each trial's
    path equals its separate run's."""
    from lerobot_safernav.sim.evaluation.runner import run_episodes
    from lerobot_safernav.testing.random_policy import random_policy

    policy = random_policy("safernav", metric_waypoint_spacing=0.05)
    settings = TaskSettings(goal_at_m=3.0, timeout_factor=0.3)
    trials = [(0, 0, 0), (7, 3, 1)]
    separate = [
        run_episode(
            CorridorTask(ScenarioSpec("te"), "robomaster", settings),
            PolicyAdapter(policy, "safernav"),
            obstacle_seed=o,
            start_seed=s,
            trial=t,
        )
        for o, s, t in trials
    ]
    batched = run_episodes(
        [CorridorTask(ScenarioSpec("te"), "robomaster", settings) for _ in trials],
        [PolicyAdapter(policy, "safernav") for _ in trials],
        trials,
    )
    assert [r.trial for r in batched] == [0, 1]
    assert separate[0].steps != separate[1].steps or not np.allclose(
        separate[0].trajectory, separate[1].trajectory
    )
    for one, together in zip(separate, batched):
        assert together.end_reason == one.end_reason and together.steps == one.steps >= 5
        np.testing.assert_allclose(together.trajectory, one.trajectory, atol=1e-5)
        np.testing.assert_allclose(together.gammas, one.gammas, atol=1e-5)
        assert together.reference_length == pytest.approx(one.reference_length)


def nan_heads(z, seg_tokens=None):
    return NavigationOutput(
        distance=torch.full((z.shape[0], 1), float("nan")),
        action=torch.full((z.shape[0], 5, 4), float("nan")),
    )


def test_a_policy_giving_nan_ends_the_trial_as_policy_nan(one_thread):
    from lerobot_safernav.testing.random_policy import random_policy

    policy = random_policy("vint", metric_waypoint_spacing=0.05)
    policy.model.heads = nan_heads  # a broken checkpoint
    result = run_episode(
        CorridorTask(ScenarioSpec("te"), "robomaster", TaskSettings(goal_at_m=3.0)),
        PolicyAdapter(policy, "vint"),
        obstacle_seed=0,
        start_seed=0,
    )
    assert result.end_reason == "policy_nan" and result.steps == 0 and not result.success


def test_the_env_refuses_nan_waypoints_with_a_clear_error():
    from lerobot_safernav.sim.env import waypoint_command

    with pytest.raises(ValueError, match="non-finite waypoints.*broken checkpoint"):
        waypoint_command(np.full(20, np.nan))


def test_nomad_care_rotates_every_sample_and_follows_the_least_turning_one():
    from types import SimpleNamespace

    from lerobot_safernav.deploy.commands import Command
    from lerobot_safernav.sim.evaluation.adapters import closest_in_bearing
    from lerobot_safernav.testing.random_policy import random_policy

    assert closest_in_bearing(np.array([[1.0, 0.0], [1.0, 1.0]]), None) == 0
    assert closest_in_bearing(np.array([[1.0, 0.0], [1.0, 1.0], [-1.0, 0.1]]), np.array([1.0, 0.9])) == 1
    assert (
        closest_in_bearing(np.array([[1.0, 0.0], [-1.0, -0.01]]), np.array([-1.0, 0.01])) == 1
    )  # wraps at pi

    def trajectory(bearing):
        steps = np.arange(1, 9)[:, None] * 0.05 * np.array([np.cos(bearing), np.sin(bearing)])
        return np.concatenate([steps, np.tile([np.cos(bearing), np.sin(bearing)], (8, 1))], axis=1)

    samples = np.stack([trajectory(b) for b in (0.0, 0.4, -0.4)])
    depth, spec = box_ahead_depth(lateral=0.2)
    adapter = CareAdapter(random_policy("nomad", metric_waypoint_spacing=0.05), "nomad+care", "robomaster")
    adapter.task = SimpleNamespace(robot_spec=spec)
    adapter.navigator = SimpleNamespace(config=SimpleNamespace(waypoint_index=2))  # the followed waypoint
    obs = SimpleNamespace(depth=depth)
    cmd = Command(0.1, 0.0, False, 0, waypoint=samples[0, 2], chunk=samples[0], samples=samples, stepped=True)
    first = adapter.decision_from(cmd, obs)
    expected, angle, _ = care_correct(samples[0], depth, spec.camera, CARE_PARAMS["robomaster"])
    np.testing.assert_allclose(first.chunk, expected)
    assert first.correction == pytest.approx(angle) and abs(angle) > 0.1  # the box ahead-left turns it
    adapter.previous_waypoint = care_correct(samples[1], depth, spec.camera, CARE_PARAMS["robomaster"])[0][2]
    second = adapter.decision_from(cmd, obs)  # the left sample, corrected, turns least from that
    np.testing.assert_allclose(
        second.chunk, care_correct(samples[1], depth, spec.camera, CARE_PARAMS["robomaster"])[0]
    )


def test_nomad_drives_a_closed_loop_trial_with_and_without_care(one_thread):
    from lerobot_safernav.testing.random_policy import random_policy

    settings = TaskSettings(goal_at_m=3.0, timeout_factor=0.05)  # 3 steps
    nomad = random_policy("nomad", metric_waypoint_spacing=0.05)
    # privileged subgoals, so a random network's distances cannot end the trial by a false arrival
    adapters = (
        PolicyAdapter(nomad, "nomad", privileged=True),
        CareAdapter(nomad, "nomad+care", "robomaster", privileged=True),
    )
    for adapter in adapters:
        result = run_episode(
            CorridorTask(ScenarioSpec("te"), "robomaster", settings), adapter, obstacle_seed=0, start_seed=0
        )
        assert result.end_reason == "timeout" and result.steps == len(result.trajectory) - 1 >= 2
        assert np.all(np.isnan(result.gammas))  # nomad: no blending
    assert len(result.corrections) >= 1 and np.all(
        np.abs(result.corrections[~np.isnan(result.corrections)]) <= np.pi / 4 + 1e-9
    )


def test_nomad_trials_repeat_whatever_the_processs_generator_held_before(one_thread):
    """NoMaD samples its trajectories from torch's global generator; run_episodes seeds it from the
    trials, so a batch of trials repeats after any other draws, and the caller's state is restored."""
    from lerobot_safernav.sim.evaluation import runner
    from lerobot_safernav.testing.random_policy import random_policy

    nomad = random_policy("nomad", metric_waypoint_spacing=0.05)
    settings = TaskSettings(goal_at_m=3.0, timeout_factor=0.1)
    trials = [(0, 0, 0), (7, 3, 1)]

    def run(global_seed: int, run_episodes=runner.run_episodes):
        torch.manual_seed(global_seed)
        results = run_episodes(
            [CorridorTask(ScenarioSpec("te"), "robomaster", settings) for _ in trials],
            [PolicyAdapter(nomad, "nomad", privileged=True) for _ in trials],
            trials,
        )
        return [r.trajectory for r in results], torch.rand(3)

    first, after_first = run(1)
    second, after_second = run(2)
    assert all(len(path) >= 5 for path in first)
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
    torch.manual_seed(1)
    assert torch.equal(after_first, torch.rand(3))  # the caller's generator, as if nothing drew from it
    assert not torch.equal(after_first, after_second)
    # the unseeded lockstep loop follows the caller's generator: without the seeding the runs differ
    unseeded = [run(seed, lambda *args: runner._run_in_lockstep(*args, None))[0] for seed in (1, 2)]
    assert any(not np.allclose(a, b) for a, b in zip(*unseeded))
    assert runner.batch_seed(trials) == runner.batch_seed(list(trials)) != runner.batch_seed(trials[:1])
