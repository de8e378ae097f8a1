"""A checkpoint carries how it is driven: the controller waypoint, the localization radius and the
close threshold are config fields saved with the policy; the Navigator, the benchmark's adapters,
lerobot-eval's env, ``safernav-replay`` and the ROS 2 node read them, and a value given there wins."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from lerobot_safernav.deploy.commands import NavigatorConfig
from lerobot_safernav.deploy.navigation import (
    DEFAULT_CLOSE_THRESHOLD,
    DEFAULT_RADIUS,
    DEFAULT_WAYPOINT_INDEX,
    Topomap,
    driving_settings,
)
from lerobot_safernav.deploy.navigator import Navigator
from lerobot_safernav.deploy.ros2_node import NodeParameters
from lerobot_safernav.envs.configs import SaferNavCorridorEnvConfig
from lerobot_safernav.testing.random_policy import random_policy


def test_an_explicit_value_wins_then_the_policy_config_then_navigates_default():
    policy = random_policy("vint", waypoint_index=1, localization_radius=2, close_threshold=1.5)
    assert driving_settings(policy.config) == (1, 2, 1.5)
    assert driving_settings(policy.config, waypoint_index=3, close_threshold=4.0) == (3, 2, 4.0)
    assert driving_settings(None) == (DEFAULT_WAYPOINT_INDEX, DEFAULT_RADIUS, DEFAULT_CLOSE_THRESHOLD)


def test_the_saved_fields_round_trip_and_a_waypoint_outside_the_horizon_is_refused(tmp_path):
    from lerobot.configs.policies import PreTrainedConfig

    policy = random_policy("gnm", waypoint_index=1, close_threshold=2.0)
    policy.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert (saved["waypoint_index"], saved["localization_radius"], saved["close_threshold"]) == (1, 4, 2.0)
    loaded = PreTrainedConfig.from_pretrained(str(tmp_path))
    assert (loaded.waypoint_index, loaded.close_threshold) == (1, 2.0)
    with pytest.raises(ValueError, match=r"waypoint_index must be within 0..len_traj_pred - 1 \(4\), got 5"):
        random_policy("vint", waypoint_index=5)


def test_the_navigator_steers_to_the_policys_saved_waypoint_unless_told_otherwise():
    policy = random_policy("vint", waypoint_index=1, close_threshold=2.0)
    rng = np.random.default_rng(0)
    topomap = Topomap([rng.integers(0, 255, (96, 128, 3), dtype=np.uint8) for _ in range(4)])
    navigator = Navigator(policy, topomap)
    assert (navigator.config.waypoint_index, navigator.config.radius, navigator.config.close_threshold) == (
        1,
        DEFAULT_RADIUS,
        2.0,
    )
    frame = rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
    cmd = navigator.step(frame, 0.0)
    np.testing.assert_allclose(cmd.waypoint, cmd.chunk[1], atol=1e-6)  # waypoint 1 of the followed chunk
    told = Navigator(policy, topomap, config=NavigatorConfig(waypoint_index=3))
    cmd = told.step(frame, 0.0)
    assert told.config.waypoint_index == 3
    np.testing.assert_allclose(cmd.waypoint, cmd.chunk[3], atol=1e-6)


def test_a_policy_saved_to_decide_at_four_hz_on_a_one_hz_context_is_driven_so():
    policy = random_policy("gnm", fps=1.0, inference_rate_hz=4.0, metric_waypoint_spacing=0.2)
    rng = np.random.default_rng(1)
    topomap = Topomap([rng.integers(0, 255, (96, 128, 3), dtype=np.uint8) for _ in range(3)])
    navigator = Navigator(policy, topomap)
    assert navigator.decisions_per_context == 4 and navigator.decision_period == 0.25


def test_the_ros2_nodes_unset_parameters_take_the_policys():
    config = NodeParameters().navigator_config()
    assert (config.waypoint_index, config.radius, config.close_threshold) == (None, None, None)
    config = NodeParameters(waypoint_index=2, radius=3, close_threshold=1.0).navigator_config()
    assert (config.waypoint_index, config.radius, config.close_threshold) == (2, 3, 1.0)


def saved_policy(path, **overrides):
    policy = random_policy("gnm", metric_waypoint_spacing=0.2, **overrides)
    policy.config.stored_image_size = [48, 64]
    policy.save_pretrained(path)
    return path


def env_config_with_argv(monkeypatch, *argv):
    monkeypatch.setattr(sys, "argv", ["lerobot-eval", *argv])
    return SaferNavCorridorEnvConfig(layout="cy")


def test_the_env_of_lerobot_eval_reads_the_evaluated_policys_config(tmp_path, monkeypatch):
    path = saved_policy(tmp_path / "p", fps=1.0, inference_rate_hz=4.0, waypoint_index=1)
    config = env_config_with_argv(monkeypatch, f"--policy.path={path}", "--env.type=safernav_corridor")
    assert (config.waypoint_index, config.radius, config.close_threshold) == (1, 4, 3.0)
    assert config.metric_waypoint_spacing == 0.2 and (config.image_height, config.image_width) == (48, 64)
    assert config.gym_kwargs["waypoint_index"] == 1 and config.features["pixels/image"].shape == (48, 64, 3)
    # a --policy.* override is what LeRobot's eval config loads too; an --env.* value wins over both
    config = env_config_with_argv(monkeypatch, f"--policy.path={path}", "--policy.waypoint_index=3")
    assert config.waypoint_index == 3
    monkeypatch.setattr(sys, "argv", ["lerobot-eval", f"--policy.path={path}"])
    assert SaferNavCorridorEnvConfig(waypoint_index=0).waypoint_index == 0
    # no policy path: the simulator's defaults
    config = env_config_with_argv(monkeypatch)
    assert (config.waypoint_index, config.metric_waypoint_spacing, config.image_height) == (2, 0.05, 64)


def test_the_env_refuses_a_policy_whose_context_its_step_rate_would_break(tmp_path, monkeypatch):
    path = saved_policy(tmp_path / "p", fps=1.0)
    with pytest.raises(ValueError) as error:
        env_config_with_argv(monkeypatch, f"--policy.path={path}")
    assert str(error.value) == (
        "the policy expects select_action at 1 Hz (fps=1, inference_rate_hz=None) but the env steps at 4 Hz; "
        "pass --policy.inference_rate_hz=4 (its context keeps its own 1 Hz spacing)"
    )
    config = env_config_with_argv(monkeypatch, f"--policy.path={path}", "--policy.inference_rate_hz=4")
    assert config.fps == 4


def test_an_episode_seed_runs_the_benchmarks_trial_of_that_index():
    from lerobot_safernav.sim.env import SaferNavCorridorEnv, trial_seed
    from lerobot_safernav.sim.evaluation.benchmark import trial_seeds

    env = SaferNavCorridorEnv(layout="te", goal_at_m=3.0, benchmark_seed=7)
    env.reset(seed=2)
    obstacle_seed, start_seed, _ = trial_seeds(7, "TE", 3)[2]
    assert env.sim.obstacle_seed == obstacle_seed == trial_seed(7, "TE", 2, 0)
    from lerobot_safernav.sim.env import CorridorTask, ScenarioSpec, TaskSettings

    task = CorridorTask(ScenarioSpec("te"), "robomaster", TaskSettings(goal_at_m=3.0))
    task.reset(obstacle_seed, np.random.default_rng(start_seed))
    np.testing.assert_array_equal(env.sim.robot.pose, task.robot.pose)  # the same randomized start


@pytest.mark.slow  # runs lerobot-eval and safernav-sim benchmark on the committed study backbone
def test_lerobot_eval_gives_the_benchmarks_privileged_trials_on_the_study_backbone(tmp_path):
    """The committed backbone saves waypoint 1 and 4 Hz decisions on its 1 Hz context: lerobot-eval
    with no driving flag gets past CY's first corner to the goal in the trials the benchmark does, with
    the same route progress; told to steer to waypoint 2 (ViNT's default) it drives other paths."""
    from pathlib import Path

    from lerobot_safernav.sim.env import CorridorTask, ScenarioSpec, TaskSettings
    from lerobot_safernav.sim.evaluation.benchmark import trial_seeds

    backbone = Path(__file__).parents[1] / "results/sim_study/backbone_episode_ends/pretrained_model_003500"
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    goal_at_m, trials = 9.0, 2  # CY's first corner (about 5.5 m along) and the straight after it
    bench = tmp_path / "bench"
    run = subprocess.run(
        [str(bin_dir / "safernav-sim"), "benchmark", "--out", str(bench), "--gnm", str(backbone)]
        + ["--methods", "gnm", "--robots", "robomaster", "--envs", "cy", "--trials", str(trials)]
        + [
            "--no-obstacles",
            "--dynamic-trials",
            "0",
            "--localization",
            "privileged",
            "--goal-at-m",
            str(goal_at_m),
        ]
        + ["--threads", "1", "--no-plots"],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    episodes = json.loads((bench / "results.json").read_text())["episodes"]

    def lerobot_eval(out, *extra):
        run = subprocess.run(
            [str(bin_dir / "lerobot-eval"), f"--policy.path={backbone}", "--env.type=safernav_corridor"]
            + [
                "--env.layout=cy",
                "--env.obstacles=false",
                f"--env.goal_at_m={goal_at_m}",
                "--env.benchmark_seed=0",
            ]
            + [
                "--seed=0",
                f"--eval.n_episodes={trials}",
                f"--eval.batch_size={trials}",
                "--policy.device=cpu",
            ]
            + [f"--output_dir={out}", *extra],
            env=env,
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert run.returncode == 0, run.stderr[-3000:]
        metrics = json.loads((out / "eval_info.json").read_text())["per_task"][0]["metrics"]
        return [{"success": s, "sum_reward": r} for s, r in zip(metrics["successes"], metrics["sum_rewards"])]

    evaluated = lerobot_eval(tmp_path / "eval")
    assert [e["success"] for e in evaluated] == [e["success"] for e in episodes] == [True] * trials
    for k, (obstacle_seed, start_seed, _) in enumerate(trial_seeds(0, "CY", trials)):
        task = CorridorTask(
            ScenarioSpec("cy", obstacles=False), "robomaster", TaskSettings(height=64, width=85)
        )
        task.reset(obstacle_seed, np.random.default_rng(start_seed))
        gained = episodes[k]["progress"] - task.route_arc()  # the benchmark's progress from its start
        assert evaluated[k]["sum_reward"] == pytest.approx(gained, abs=1e-3)
    # a --policy.* override reaches the env: steered to waypoint 2 the same trials drive other paths
    at_waypoint_2 = lerobot_eval(tmp_path / "eval_wp2", "--policy.waypoint_index=2")
    for ours, theirs in zip(evaluated, at_waypoint_2):
        assert abs(ours["sum_reward"] - theirs["sum_reward"]) > 1e-3
