"""lerobot-eval with several environments: LeRobot's AsyncVectorEnv workers (forkserver) start from a
fresh interpreter and unpickle the env factory, so the gym id must be registered by what they import."""

import json
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

from test_sim_env import save_random_checkpoint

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
