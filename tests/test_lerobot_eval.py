"""lerobot-eval with several environments: LeRobot's AsyncVectorEnv workers (forkserver) start from a
fresh interpreter and unpickle the env factory, so the gym id must be registered by what they import;
the per-episode metrics are those of a batch of one, whatever the batch size, sync or async."""

import json
import multiprocessing
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from test_sim_env import save_random_checkpoint

from lerobot_safernav.policies.safernav.configuration_safernav import SaferNavConfig

ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}


def test_unpickling_the_env_config_in_a_fresh_interpreter_registers_the_gym_id(tmp_path):
    """What a vector-env worker does: unpickle the config (nothing else imported), then gym.make."""
    from lerobot.envs.factory import make_env_config

    config = make_env_config("safernav_corridor", goal_at_m=3.0, episode_length=3)
    (tmp_path / "config.pkl").write_bytes(pickle.dumps(config))
    script = textwrap.dedent("""
        import pickle, sys
        import gymnasium as gym
        config = pickle.loads(open(sys.argv[1], "rb").read())
        assert config.gym_id in gym.registry, sorted(gym.registry)[-5:]
        assert "lerobot_safernav.sim.env" not in sys.modules  # registering does not import the simulator
        env = gym.make(config.gym_id, disable_env_checker=True, **config.gym_kwargs)
        obs, _ = env.reset(seed=0)
        print(env.spec.max_episode_steps, obs["pixels"]["mask"].shape)
    """)
    result = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "config.pkl")],
        cwd=tmp_path,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.split()[-4:] == ["3", "(64,", "85,", "3)"]


@pytest.mark.slow  # launches lerobot-eval
def test_lerobot_eval_runs_two_async_envs(tmp_path):
    checkpoint = tmp_path / "policy"
    save_random_checkpoint(checkpoint)
    out = tmp_path / "eval"
    result = subprocess.run(
        [
            str(Path(sys.executable).parent / "lerobot-eval"),
            f"--policy.path={checkpoint}",
            "--env.type=safernav_corridor",
            "--env.goal_at_m=3",
            "--env.episode_length=3",
            "--eval.n_episodes=2",
            "--eval.batch_size=2",
            "--eval.use_async_envs=true",
            "--policy.device=cpu",
            f"--output_dir={out}",
        ],
        cwd=tmp_path,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-4000:]
    assert "Making environment (batch_size=2, async=True)" in result.stdout + result.stderr
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    metrics = info["per_task"][0]["metrics"]
    assert metrics["successes"] == [False, False]  # 3 steps cannot reach a goal 3 m away
    rewards = metrics["sum_rewards"]
    assert len(rewards) == 2 and rewards[0] != rewards[1]  # two envs, seeded differently: different starts
    for episode in (0, 1):
        assert (out / "videos" / "safernav_corridor_0" / f"eval_episode_{episode}.mp4").stat().st_size > 0


# TE's first metre: the goal node is 1.2 m along the route, claimed after 12-16 steps from the
# randomized starts of seeds 1000-1004, so the episodes of a batch end at different steps.
SHORT_EVAL = dict(goal_at_m=1.0, episode_length=40)
START_SEED, N_EPISODES = 1000, 5
BATCHES = [(1, False), (2, False), (2, True), (5, False), (5, True)]  # (batch_size, use_async_envs)


def follow_centreline(state: torch.Tensor) -> torch.Tensor:
    """(B, 3) poses -> (B, 20) waypoints towards the point 0.3 m ahead on TE's first straight
    (y = 0), elementwise per sample so that the batch size cannot change an action's bits."""
    x, y, yaw = state.double().unbind(-1)
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    ahead, left = cos * 0.3 - sin * y, -sin * 0.3 - cos * y  # (0.3, -y) in the robot frame
    waypoints = torch.zeros(x.shape[0], 5, 4, dtype=torch.float64)
    waypoints[:, :, 0], waypoints[:, :, 1], waypoints[:, :, 2] = ahead[:, None] / 3, left[:, None] / 3, 1.0
    return waypoints.reshape(x.shape[0], -1).float()


class CentrelineFollower(PreTrainedPolicy):
    """A tiny deterministic policy for lerobot-eval: :func:`follow_centreline` of ``observation.state``."""

    config_class = SaferNavConfig
    name = "centreline_follower"

    def get_optim_params(self) -> dict:
        return {}

    def reset(self) -> None:
        pass

    def forward(self, batch):
        raise NotImplementedError

    def predict_action_chunk(self, batch, **kwargs):
        return self.select_action(batch)[:, None]

    def select_action(self, batch, **kwargs):
        return follow_centreline(batch["observation.state"])


def evaluate(batch_size: int, use_async_envs: bool) -> dict:
    """What lerobot-eval writes to eval_info.json (eval_main's eval_policy_all), run in-process."""
    from conftest import make_safernav_config
    from lerobot.envs.factory import make_env, make_env_config, make_env_pre_post_processors
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
    from lerobot.scripts.lerobot_eval import eval_policy_all

    config = make_env_config("safernav_corridor", **SHORT_EVAL)
    envs = make_env(config, n_envs=batch_size, use_async_envs=use_async_envs)
    env_pre, env_post = make_env_pre_post_processors(env_cfg=config, policy_cfg=make_safernav_config())
    return eval_policy_all(
        envs,
        CentrelineFollower(make_safernav_config()),
        env_pre,
        env_post,
        PolicyProcessorPipeline(steps=[]),
        PolicyProcessorPipeline(
            steps=[], to_transition=policy_action_to_transition, to_output=transition_to_policy_action
        ),
        n_episodes=N_EPISODES,
        start_seed=START_SEED,
    )


def episode_alone(seed: int) -> dict:
    """One episode of the env on its own (no vector env, no LeRobot), driven by the same policy."""
    from lerobot.envs.factory import make_env_config

    config = make_env_config("safernav_corridor", **SHORT_EVAL)
    env = gym.make(config.gym_id, disable_env_checker=True, **config.gym_kwargs)
    observation, _ = env.reset(seed=seed)
    rewards, done = [], False
    while not done:
        action = follow_centreline(torch.from_numpy(observation["agent_pos"])[None])[0].numpy()
        observation, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        done = terminated or truncated
    env.close()
    return {"sum_reward": float(np.sum(rewards)), "max_reward": max(rewards), "steps": len(rewards), **info}


@pytest.mark.slow  # lerobot-eval's rollouts, sync and async, several batch sizes
def test_lerobot_eval_per_episode_metrics_do_not_depend_on_the_batch_size():
    """Every per-episode field of eval_info.json is the same for batch sizes 1, 2 and 5, sync and async;
    a finished sub-env no longer adds the first reward of its auto-reset episode. The fields are the
    paper's goal reached (success) and the route progress [m] (sum_reward) of each episode alone."""
    # The async workers fork from a forkserver that has imported the simulator and LeRobot once.
    multiprocessing.set_forkserver_preload(["lerobot_safernav.envs.configs", "lerobot_safernav.sim.env"])
    results = {batch: evaluate(*batch) for batch in BATCHES}
    per_episode = {
        batch: {k: info["per_task"][0]["metrics"][k] for k in ("sum_rewards", "max_rewards", "successes")}
        for batch, info in results.items()
    }
    alone = [episode_alone(START_SEED + i) for i in range(N_EPISODES)]
    assert len({e["steps"] for e in alone}) > 1  # the batches hold sub-envs that end before the others
    alone_metrics = {
        "sum_rewards": pytest.approx([e["sum_reward"] for e in alone], rel=1e-12),  # torch's summation order
        "max_rewards": [e["max_reward"] for e in alone],
        "successes": [e["is_success"] for e in alone],
    }
    assert per_episode[(1, False)] == alone_metrics
    assert all(e["is_success"] and e["end_reason"] == "goal_node" for e in alone)
    for batch in BATCHES[1:]:
        assert per_episode[batch] == per_episode[(1, False)], batch
        for key in ("avg_sum_reward", "avg_max_reward", "pc_success", "n_episodes"):
            assert results[batch]["overall"][key] == results[(1, False)]["overall"][key], (batch, key)
