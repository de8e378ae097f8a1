"""The corridor env: gymnasium's checker, trials built on the obstacle-free topomap twin, the PD
action path, end conditions, the lerobot-eval contract (features, env processor, a real run)."""

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from lerobot_safernav import schema
from lerobot_safernav.deploy import navigation
from lerobot_safernav.sim.datagen import METRIC_WAYPOINT_SPACING
from lerobot_safernav.sim.env import (
    GYM_ID,
    CorridorTask,
    SaferNavCorridorEnv,
    ScenarioSpec,
    TaskSettings,
    privileged_subgoal,
    trial_layouts,
    waypoint_command,
)
from lerobot_safernav.sim.world.geometry import point_at_arclength
from lerobot_safernav.sim.world.scene import KIND_BOX, KIND_ROBOT, KIND_WALL

SHORT = dict(layout="te", goal_at_m=3.0)  # TE's first 3 m: 10 topomap nodes


def forward_action(x=0.1, y=0.0):
    """20 action values whose waypoint 2 is (x, y) and heading straight."""
    action = np.zeros((5, 4), np.float32)
    action[:, 0], action[:, 1], action[:, 2] = x, y, 1.0
    return action.reshape(-1)


def test_env_passes_gymnasium_env_checker_without_warnings():
    from gymnasium.utils.env_checker import check_env

    env = gym.make(GYM_ID, render_mode="rgb_array", **SHORT)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [
        str(w.message) for w in caught if "WARN" in str(w.message)
    ] == []  # gymnasium's logger.warn prefix
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (128, 518, 3)  # 3 panels of 85 + 2 gaps, x2, even
    assert env.spec.max_episode_steps == 1500


def test_trial_obstacles_go_into_the_topomap_corridor_and_the_topomap_has_none():
    spec = ScenarioSpec("te")
    free, test = trial_layouts(spec, obstacle_seed=7)
    walls = lambda layout: np.array([b.center for b in layout.world.boxes if b.kind == KIND_WALL])  # noqa: E731
    assert np.array_equal(walls(free), walls(test))  # same building: walls, doors, posters
    assert sum(b.kind == KIND_BOX for b in free.world.boxes) == 0
    assert len(test.obstacle_ids) == 8 and all(
        test.world.box(i).ood for i in test.obstacle_ids
    )  # TE's 8 OOD boxes
    _, other = trial_layouts(spec, obstacle_seed=8)
    assert not np.allclose(
        [test.world.box(i).center for i in test.obstacle_ids],
        [other.world.box(i).center for i in other.obstacle_ids],
    )
    _, dynamic = trial_layouts(ScenarioSpec("cy", obstacles=False, dynamic="front_approach"), obstacle_seed=3)
    assert [b.kind for b in dynamic.world.boxes].count(KIND_ROBOT) == 1 and dynamic.obstacle_ids == []
    assert dynamic.world.box(dynamic.dynamic.object_id).kind == KIND_ROBOT


def test_topomap_nodes_are_every_six_expert_frames_and_end_at_the_goal():
    task = CorridorTask(ScenarioSpec("te"), "robomaster", TaskSettings(goal_at_m=3.0))
    task.reset(0, np.random.default_rng(0))
    rec = task.recorded
    gaps = np.diff(rec.node_arcs)
    assert np.allclose(gaps[:5], 0.3, atol=0.01)  # on the first straight: 6 frames x 0.05 m at 0.2 m/s
    assert np.all(gaps > 0.1)  # (the expert cuts the corner of the turn a little)
    assert rec.node_arcs[-1] >= 3.0 > rec.node_arcs[-2]
    assert rec.expert_steps == 6 * (len(rec.node_arcs) - 1)
    assert len(rec.topomap) == len(rec.node_poses) and rec.topomap[0].shape == (64, 85, 3)
    assert task.max_steps == 3 * rec.expert_steps


def test_step_drives_waypoint_two_through_the_pd_controller():
    assert waypoint_command(forward_action(0.1, 0.0)) == pytest.approx(
        (0.2, 0.0)
    )  # 0.1 m / 0.25 s -> 0.4, clipped
    assert waypoint_command(forward_action(0.025, 0.0)) == pytest.approx((0.1, 0.0))
    v, w = waypoint_command(forward_action(0.05, 0.05))
    assert v == pytest.approx(0.2) and w == pytest.approx(0.8)  # atan(1) / 0.25 = 3.1 -> 0.8 rad/s
    env = SaferNavCorridorEnv(**SHORT)
    env.reset(seed=0, options={"obstacle_seed": 0})
    start = env.sim.robot.pose.copy()
    _, reward, *_, info = env.step(forward_action(0.1, 0.0))
    moved = env.sim.robot.pose - start
    assert np.hypot(*moved[:2]) == pytest.approx(0.05, abs=1e-9) and moved[2] == pytest.approx(0.0, abs=1e-12)
    assert info["path_length"] == pytest.approx(0.05) and info["time"] == 0.25
    assert reward == pytest.approx(0.05, abs=0.01)  # route progress


def face(env, heading):
    """Turn in place to a world heading: 0.8 rad/s turns, then an exact heading waypoint."""
    for _ in range(20):
        error = float(np.angle(np.exp(1j * (heading - env.sim.robot.pose[2]))))
        if abs(error) <= 0.2:
            break
        env.step(forward_action(0.0, np.sign(error) * 0.05))  # sideways waypoint: turn at the limit
    action = np.zeros((5, 4), np.float32)
    action[:, 2], action[:, 3] = np.cos(error), np.sin(error)  # waypoint at the robot: turn to its heading
    env.step(action.reshape(-1))


def test_driving_into_a_wall_is_one_collision_then_stuck():
    env = SaferNavCorridorEnv(stuck_seconds=10.0, **SHORT)
    env.reset(seed=0, options={"obstacle_seed": 0})
    face(env, np.pi / 2)  # TE starts heading +x: the left wall is 0.89 m from the centreline
    assert env.sim.robot.pose[2] == pytest.approx(np.pi / 2, abs=1e-6)
    for _ in range(60):
        _, _, terminated, truncated, info = env.step(forward_action(0.1, 0.0))
        if terminated:
            break
    assert terminated and not truncated
    assert info["end_reason"] == "stuck" and not info["is_success"] and info["time"] == pytest.approx(10.0)
    # pressing against the wall for seconds is one contact onset, a wall contact, not an obstacle collision
    assert info["wall_contacts"] == 1 and info["collisions"] == 0 and info["moving_obstacle_collisions"] == 0
    assert env.sim.robot.pose[1] == pytest.approx(
        1.78 / 2 - 0.16, abs=0.01
    )  # wall face minus half the footprint length


def test_contacts_are_attributed_to_what_was_touched():
    """A box ahead is an obstacle collision (kind "box"); the moving robot is one of kind "robot"
    and counts for Table 2; a wall touched at the same time is a wall contact beside it, and a box
    passed within the 1 cm release distance while grinding a wall is not touched."""
    task = CorridorTask(
        ScenarioSpec("te", obstacles=False), "robomaster", TaskSettings(goal_at_m=3.0, randomize_start=False)
    )
    task.reset(0, np.random.default_rng(0))
    world, x, y = task.layout.world, *task.robot.pose[:2]
    appearance = world.boxes[0].appearance
    world.add_box([x + 0.6, y], [0.1, 0.3], 0.0, 0.5, kind=KIND_BOX, appearance=appearance)
    for _ in range(12):
        task.step(0.2, 0.0)
    assert task.metrics()["collisions"] == 1 and task.metrics()["wall_contacts"] == 0
    assert task.trace.collision_kinds == ["box"] and len(task.trace.collision_points) == 1
    assert task.metrics()["moving_obstacle_collisions"] == 0

    task.reset(0, np.random.default_rng(0))
    world = task.layout.world
    world.add_box([x + 0.6, y], [0.15, 0.15], 0.0, 0.3, kind=KIND_ROBOT, appearance=appearance)
    for _ in range(12):
        task.step(0.2, 0.0)
    m = task.metrics()
    assert (
        m["collisions"] == 1
        and m["moving_obstacle_collisions"] == 1
        and task.trace.collision_kinds == ["robot"]
    )
    assert task.trace.moving_obstacle_seen  # touched means met, even without a dynamic layout's view check

    # driving along the left wall 1 mm off it (in contact) beside a long box 4 mm off the robot's right
    # side: one wall contact and no collision (each object's contact has its own hysteresis: the box is
    # never within the 2 mm that starts a contact, though within the wall contact's 1 cm release distance)
    task.reset(0, np.random.default_rng(0))
    world, half_width = task.layout.world, task.robot_spec.half_size[1]
    wall_y = y + 1.78 / 2
    task.robot.pose[:] = [x + 0.5, wall_y - half_width - 0.001, 0.0]
    box_top = task.robot.pose[1] - half_width - 0.004
    world.add_box([x + 1.0, box_top - 0.05], [0.8, 0.05], 0.0, 0.5, kind=KIND_BOX, appearance=appearance)
    gaps = []
    for _ in range(8):
        task.step(0.2, 0.0)
        gaps.append(task.robot.gaps(world, task.robot.pose, np.array([len(world.boxes) - 1]))[0])
    assert min(gaps) > 0.002 and max(gaps) < 0.01
    m = task.metrics()
    assert m["wall_contacts"] == 1 and m["collisions"] == 0


def test_privileged_subgoal_follows_vints_rule_on_true_distances():
    task = CorridorTask(
        ScenarioSpec("te", obstacles=False), "robomaster", TaskSettings(goal_at_m=3.0, randomize_start=False)
    )
    task.reset(0, np.random.default_rng(0))
    # at the start (node 0 within 3 steps) ViNT follows node 1 and localizes there
    assert privileged_subgoal(task, 0) == (1, 1)
    task.robot.pose[:2] = task.recorded.node_poses[4, :2] + [0.2, 0.0]  # 4 steps past node 4, 2 before node 5
    assert privileged_subgoal(task, 1) == (6, 6)


def test_privileged_subgoal_counts_only_the_nodes_ahead_of_the_robot():
    """0.05 m past node 4 at 0.2 m per step: node 4 is a quarter step behind, node 5 (0.3 m on) 1.25
    steps ahead. By |arc gap| node 4 would be the nearest, within 3 steps, so node 5 would be followed;
    a node behind has no temporal distance, so node 5 is the nearest, within 3 steps: node 6 is."""
    task = CorridorTask(
        ScenarioSpec("te", obstacles=False), "robomaster", TaskSettings(goal_at_m=3.0, randomize_start=False)
    )
    task.reset(0, np.random.default_rng(0))
    arcs = task.recorded.node_arcs
    point, heading = point_at_arclength(task.layout.route, arcs[4] + 0.05)
    task.robot.pose[:] = [point[0], point[1], heading]
    assert np.abs(arcs - task.route_arc()).argmin() == 4  # what the |arc gap| rule would localize from
    assert privileged_subgoal(task, 4, metric_waypoint_spacing=0.2) == (6, 6)
    # 0.05 m before node 5 instead: node 5 (a quarter step ahead) is the nearest either way
    point, heading = point_at_arclength(task.layout.route, arcs[5] - 0.05)
    task.robot.pose[:] = [point[0], point[1], heading]
    assert privileged_subgoal(task, 4, metric_waypoint_spacing=0.2) == (6, 6)
    # every candidate of node 0's window (nodes 0-5) behind the robot: the window's last node
    point, heading = point_at_arclength(task.layout.route, arcs[8])
    task.robot.pose[:] = [point[0], point[1], heading]
    assert privileged_subgoal(task, 0, metric_waypoint_spacing=0.2) == (5, 5)


def test_privileged_localization_claims_the_goal_only_within_the_close_threshold_of_it():
    """At 0.2 m per step ViNT's rule would localize at the goal node 1 m + 3 steps before it; the
    privileged rule claims the goal only once the goal node itself is within 3 steps."""
    task = CorridorTask(
        ScenarioSpec("te", obstacles=False),
        "robomaster",
        TaskSettings(goal_at_m=6.0, topomap_every=20, randomize_start=False),
    )
    task.reset(0, np.random.default_rng(0))
    goal = task.recorded.goal_node
    arcs = task.recorded.node_arcs
    assert arcs[goal] - arcs[goal - 1] > 0.6  # nodes farther apart than the close threshold (0.6 m)
    route = task.layout.route

    def at_arc(arc):  # the robot on the route centreline at arc length ``arc``
        lengths = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))]
        i = min(np.searchsorted(lengths, arc, side="right") - 1, len(route) - 2)
        t = (arc - lengths[i]) / (lengths[i + 1] - lengths[i])
        task.robot.pose[:2] = route[i] + t * (route[i + 1] - route[i])

    at_arc(arcs[goal - 1] + 0.1)  # ViNT's rule: node goal-1 within 3 steps -> localized at the goal
    assert (
        navigation.chosen_candidate(np.abs(arcs[goal - 4 : goal + 1] - task.route_arc()) / 0.2, 3.0)[1] == 4
    )
    assert privileged_subgoal(task, goal - 2, metric_waypoint_spacing=0.2) == (goal, goal - 1)
    at_arc(arcs[goal] - 0.5)  # the goal node within 2.5 steps: claimed
    assert privileged_subgoal(task, goal - 1, metric_waypoint_spacing=0.2) == (goal, goal)


@pytest.mark.parametrize("spacing, claimed", [(0.2, True), (0.05, False)])
def test_env_localization_counts_distances_in_the_policys_steps(spacing, claimed):
    """0.5 m before the goal node is 2.5 steps of a 1 Hz (0.2 m) policy, inside the close threshold
    (3 steps): claimed; for a 0.05 m policy it is 10 steps: not yet."""
    from lerobot_safernav.envs.configs import SaferNavCorridorEnvConfig

    assert SaferNavCorridorEnvConfig().metric_waypoint_spacing == METRIC_WAYPOINT_SPACING  # the sim's default
    env = SaferNavCorridorEnv(
        layout="te", obstacles=False, goal_at_m=6.0, topomap_every=20, metric_waypoint_spacing=spacing
    )
    env.reset(seed=0)
    goal, arcs = env.sim.recorded.goal_node, env.sim.recorded.node_arcs
    env._closest = goal - 1
    point, heading = point_at_arclength(env.sim.layout.route, arcs[goal] - 0.5)
    env.sim.robot.pose[:] = [point[0], point[1], heading]
    _, _, terminated, _, info = env.step(forward_action(0.0, 0.0))
    assert terminated == claimed and info["is_success"] == claimed
    assert info["closest_node"] == (goal if claimed else goal - 1)


def test_env_follows_the_expert_to_the_goal_without_collisions():
    """Waypoints from the recorded obstacle-free traversal drive the env to a success."""
    env = SaferNavCorridorEnv(obstacles=False, **SHORT)
    env.reset(seed=3)
    path = env.sim.recorded.expert_path
    for _ in range(200):
        pose = env.sim.robot.pose
        ahead = path[min(np.argmin(np.linalg.norm(path - pose[:2], axis=1)) + 3, len(path) - 1)]
        c, s = np.cos(pose[2]), np.sin(pose[2])
        dx, dy = ahead - pose[:2]
        _, _, terminated, truncated, info = env.step(forward_action(c * dx + s * dy, -s * dx + c * dy))
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and info["end_reason"] == "goal_node"
    assert info["collisions"] == 0 and info["distance_to_goal"] <= 0.75
    # the goal node is 3 m along the route; the claim comes <= 0.45 m early and the start is up to 0.3 m in
    expert_length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    assert expert_length - 0.8 < info["path_length"] < expert_length + 0.1


def test_lerobot_maps_env_observations_to_the_policy_keys():
    from lerobot.envs.factory import make_env_config
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    config = make_env_config("safernav_corridor", layout="te", goal_at_m=3.0)
    assert config.gym_id == GYM_ID
    features = env_to_policy_features(config)
    assert (
        features[schema.IMAGE_KEY].shape
        == features[schema.MASK_KEY].shape
        == features[schema.GOAL_IMAGE_KEY].shape
        == (3, 64, 85)
    )
    assert features[schema.ACTION_KEY].shape == (20,)
    envs = config.create_envs(n_envs=1)
    vec = envs["safernav_corridor"][0]
    obs, _ = vec.reset(seed=0)
    assert vec.call("_max_episode_steps")[0] == 1500
    env_pre, _ = config.get_env_processors()
    batch = env_pre(preprocess_observation(obs))
    for key in (schema.IMAGE_KEY, schema.MASK_KEY, schema.GOAL_IMAGE_KEY):
        assert batch[key].shape == (1, 3, 64, 85) and batch[key].dtype == torch.float32
    assert set(torch.unique(batch[schema.MASK_KEY]).tolist()) == {0.0, 1.0}
    assert not any(k.startswith("observation.images.") for k in batch)
    vec.close()


def test_saved_policy_processors_accept_lerobot_evals_overrides(tmp_path):
    """lerobot-eval loads the policy pipeline with an override for 'rename_observations_processor';
    the loader refuses overrides for steps the saved pipeline does not have."""
    from conftest import make_safernav_config
    from lerobot.processor import PolicyProcessorPipeline

    from lerobot_safernav.policies.processor_navigation import make_navigation_pre_post_processors

    pre, _ = make_navigation_pre_post_processors(make_safernav_config())
    pre.save_pretrained(tmp_path)
    PolicyProcessorPipeline.from_pretrained(
        tmp_path,
        config_filename="policy_preprocessor.json",
        overrides={
            "device_processor": {"device": "cpu"},
            "rename_observations_processor": {"rename_map": {}},
        },
    )


def save_random_checkpoint(path: Path) -> None:
    """A random-init safernav policy (BatchNorm calibrated) saved with its processors, as
    lerobot-train saves them."""
    from lerobot_safernav.policies.processor_navigation import make_navigation_pre_post_processors
    from lerobot_safernav.testing.random_policy import random_policy

    policy = random_policy("safernav", metric_waypoint_spacing=0.05)
    policy.save_pretrained(path)
    pre, post = make_navigation_pre_post_processors(policy.config)
    pre.save_pretrained(path)
    post.save_pretrained(path)
    saved = path / "policy_preprocessor.json"
    steps = json.loads(saved.read_text())
    if not any(s.get("registry_name") == "rename_observations_processor" for s in steps["steps"]):
        # Until processor_navigation's pipeline has the step (see the test above), add the identity
        # rename that lerobot-eval overrides, so this test checks the env side of the contract.
        steps["steps"].insert(
            0, {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}}
        )
        saved.write_text(json.dumps(steps, indent=2))


@pytest.mark.slow  # launches lerobot-eval
def test_lerobot_eval_runs_an_episode_of_the_env(tmp_path):
    checkpoint = tmp_path / "policy"
    save_random_checkpoint(checkpoint)
    out = tmp_path / "eval"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    result = subprocess.run(
        [
            str(Path(sys.executable).parent / "lerobot-eval"),
            f"--policy.path={checkpoint}",
            "--env.type=safernav_corridor",
            "--env.goal_at_m=3",
            "--env.episode_length=3",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            "--policy.device=cpu",
            f"--output_dir={out}",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-4000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    assert info["per_task"][0]["metrics"]["successes"] == [False]  # 3 steps cannot reach a goal 3 m away
    assert (out / "videos" / "safernav_corridor_0" / "eval_episode_0.mp4").stat().st_size > 0
