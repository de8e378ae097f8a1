import os

import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")
torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))


def make_safernav_config(**overrides):
    from lerobot_safernav.policies.safernav.configuration_safernav import SaferNavConfig
    from lerobot_safernav.schema import policy_features

    inputs, outputs = policy_features()
    overrides.setdefault("allow_random_backbone", True)  # unit tests use random weights on purpose
    return SaferNavConfig(device="cpu", input_features=inputs, output_features=outputs, **overrides)


@pytest.fixture(scope="session")
def safernav_policy():
    from lerobot_safernav.policies.safernav.modeling_safernav import SaferNavPolicy

    torch.manual_seed(0)
    return SaferNavPolicy(make_safernav_config())


def _small_sim_dataset(tmp_path_factory, storage: str, height: int = 64, width: int = 85):
    from lerobot_safernav.sim.datagen import generate_dataset

    root = tmp_path_factory.mktemp(f"sim_data_{storage}_{height}") / "dataset"
    generate_dataset(
        root,
        "local/safernav_test",
        num_episodes=3,
        obstacles=True,
        seed=5,
        layout_kwargs={"length_range": (5.0, 6.0)},
        storage=storage,
        progress=False,
        height=height,
        width=width,
    )
    return root


@pytest.fixture(scope="session")
def sim_dataset(tmp_path_factory):
    """A small simulated SAFER-Nav dataset (3 expert episodes with obstacles), made once per run."""
    return _small_sim_dataset(tmp_path_factory, "image")


@pytest.fixture(scope="session")
def sim_dataset_96(tmp_path_factory):
    """The same episodes at 96x128, large enough for NoMaD's 96x96 input."""
    return _small_sim_dataset(tmp_path_factory, "image", 96, 128)


@pytest.fixture(scope="session")
def sim_dataset_video(tmp_path_factory):
    """The same episodes as ``sim_dataset``, stored as lossless video."""
    return _small_sim_dataset(tmp_path_factory, "video")
