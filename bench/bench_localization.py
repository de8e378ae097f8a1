"""Closed-loop cost of ViNT's topomap localization against privileged localization, per env step.

    PYTHONPATH=. .venv/bin/python bench/bench_localization.py [--trials 2] [--rounds 2] [--envs te,cy]

The study's primary benchmark localizes each method by its own distance head over the topomap window
(``BenchmarkSettings.localization="policy"``); the privileged setting takes the subgoal from the true
route position. This runs the same trials (RoboMaster, ``--envs`` with the OOD boxes, waypoint 1) of
the study's methods in both settings, alternating them ``--rounds`` times in one process, and prints
each method's seconds of process CPU per env step in either setting and their ratio (process CPU, not
wall time: the figure a shared machine disturbs least). GNM is the committed study backbone;
SAFER-Nav is random-init heads on it (its segmentation encoder uncalibrated), NoMaD a random-init
NoMaD on ``conv4`` at 85x64: the networks the study's runs give, so the same cost per step, not the
same trajectories (the comparison is per step).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from lerobot.policies.factory import get_policy_class

from lerobot_safernav import schema
from lerobot_safernav.sim.evaluation.benchmark import BenchmarkSettings, run_benchmark
from lerobot_safernav.testing.random_policy import random_policy

BACKBONE = Path(__file__).parents[1] / "results/sim_study/backbone_episode_ends/pretrained_model_003500"
METHODS = ("gnm", "gnm+care", "safernav", "nomad", "nomad+care")


def save_checkpoints(folder: Path) -> dict[str, str]:
    """The committed GNM, SAFER-Nav's random-init heads on it and a random-init NoMaD, as checkpoints."""
    policy_class = get_policy_class("safernav")
    inputs, outputs = schema.policy_features()
    config = policy_class.config_class(
        input_features=inputs,
        output_features=outputs,
        device="cpu",
        backbone="gnm",
        vint_checkpoint=str(BACKBONE),
        image_encoder="conv4",
        seg_cell_batch_norm=True,
        freeze_seg_encoder=True,
    )
    policy_class(config).save_pretrained(folder / "safernav")
    random_policy("nomad", image_encoder="conv4", image_height=64, image_width=85).save_pretrained(
        folder / "nomad"
    )
    return {"gnm": str(BACKBONE), "safernav": str(folder / "safernav"), "nomad": str(folder / "nomad")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=2, help="per env")
    parser.add_argument("--rounds", type=int, default=2, help="alternations of the two settings")
    parser.add_argument("--envs", default="te,cy")
    parser.add_argument("--methods", default=",".join(METHODS))
    args = parser.parse_args()
    methods, envs = args.methods.split(","), args.envs.split(",")
    # random-init heads' small activations must not hit slow denormal arithmetic
    torch.set_flush_denormal(True)
    cpu = {(m, loc): 0.0 for m in methods for loc in ("policy", "privileged")}
    steps = dict.fromkeys(cpu, 0)
    with tempfile.TemporaryDirectory() as tmp:
        checkpoints = save_checkpoints(Path(tmp))
        for round_ in range(args.rounds):
            for localization in ("policy", "privileged"):
                for method in methods:
                    settings = BenchmarkSettings(
                        robots=["robomaster"],
                        envs=envs,
                        dynamic=[],
                        trials=args.trials,
                        seed=round_,
                        localization=localization,
                        waypoint_index=1,
                        plots=False,
                    )
                    started = time.process_time()
                    report = run_benchmark(checkpoints, [method], settings, Path(tmp) / "out")
                    cpu[method, localization] += time.process_time() - started
                    steps[method, localization] += sum(r.steps for r in report.results)
    runs = args.rounds * len(envs) * args.trials
    print(f"\nCPU per env step, {runs} trials per method and setting ({', '.join(envs)}):")
    print("| method | topomap (policy) | privileged | ratio |")
    print("|---|---:|---:|---:|")
    for method in methods:
        topo = cpu[method, "policy"] / steps[method, "policy"]
        priv = cpu[method, "privileged"] / steps[method, "privileged"]
        print(f"| {method} | {1000 * topo:.1f} ms | {1000 * priv:.1f} ms | {topo / priv:.2f} |")
    print(
        "env steps per trial, topomap / privileged: "
        + ", ".join(
            f"{m} {steps[m, 'policy'] / runs:.0f} / {steps[m, 'privileged'] / runs:.0f}" for m in methods
        )
    )


if __name__ == "__main__":
    main()
