"""A converted dataset trains with ``lerobot-train --policy.type=safernav`` (runs once the policy exists)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest
from tiny_segmenters import one_torch_thread, tiny_oneformer_dir  # noqa: F401 (fixture)

from dataset_conversion.convert import RunOptions, SegmenterOptions, run_conversion
from dataset_conversion.sources import VintTrajectorySource
from lerobot_safernav.testing.synthetic import straight_poses, write_vint_trajectory
from lerobot_safernav.testing.tiny_models import corridor_frames

POLICY_MISSING = importlib.util.find_spec("lerobot_safernav.policies.safernav.modeling_safernav") is None


@pytest.mark.slow  # launches lerobot-train
@pytest.mark.skipif(
    POLICY_MISSING,
    reason="lerobot_safernav.policies.safernav.modeling_safernav (the policy) does not exist yet",
)
def test_converted_dataset_trains_with_lerobot_train(tmp_path, tmp_path_factory):
    tree = tmp_path / "tree"
    for k in range(3):
        positions, yaws = straight_poses(14, step_m=0.255, heading=0.2 * k)
        write_vint_trajectory(
            tree, f"traj_{k}", corridor_frames(14, height=48, width=64, seed=40 + k), positions, yaws
        )
    dataset = tmp_path / "dataset"
    model = tiny_oneformer_dir(tmp_path_factory)
    run_conversion(
        VintTrajectorySource(str(tree)),
        RunOptions(
            output=dataset,
            segmenter=SegmenterOptions(spec=f"oneformer:{model}", device="cpu"),
            metric_waypoint_spacing=0.255,
            val_fraction=0.34,
        ),
    )
    out = tmp_path / "train_out"
    cmd = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=safernav",
        "--dataset.repo_id=local/x",
        f"--dataset.root={dataset}",
        "--steps=2",
        "--batch_size=2",
        "--num_workers=0",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.allow_random_backbone=true",
        f"--output_dir={out}",
        "--dataset.eval_split=0.3333333333333333",
        "--log_freq=1",
    ]
    # one BLAS/OpenMP thread: on a shared 2-core machine, competing threads made a step take 50 s instead of 1.3 s
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "WANDB_MODE": "disabled",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }
    result = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert result.returncode == 0, (result.stdout[-2000:], result.stderr[-4000:])
    checkpoint = out / "checkpoints" / "000002" / "pretrained_model"
    assert (checkpoint / "model.safetensors").is_file() and (checkpoint / "config.json").is_file()
