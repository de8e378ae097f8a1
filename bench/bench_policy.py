"""CPU cost of training and running the policies, measured side by side in one run.

    .venv/bin/python bench/bench_policy.py [--threads 2] [--batch 8] [--steps 6]

Prints: training throughput (samples/s, forward + backward + AdamW step on in-memory batches) of
SAFER-Nav with the frozen backbone (the paper's setting) against a fully trainable one; data loading
throughput of LeRobot's 26-frame goal window against a 6-frame context-only window; select_action
latency (ms) of safernav, vint and nomad (8 trajectories x 10 DDPM steps at 96x96, as NoMaD deploys).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from timing import median_seconds, parse_args_with_tiny  # noqa: E402  (bench/ is the script's folder)

from lerobot_safernav import schema  # noqa: E402
from lerobot_safernav.policies.nomad.configuration_nomad import NoMaDConfig  # noqa: E402
from lerobot_safernav.policies.nomad.modeling_nomad import NoMaDPolicy  # noqa: E402
from lerobot_safernav.policies.safernav.configuration_safernav import SaferNavConfig  # noqa: E402
from lerobot_safernav.policies.safernav.modeling_safernav import SaferNavPolicy  # noqa: E402
from lerobot_safernav.policies.vint.configuration_vint import ViNTConfig  # noqa: E402
from lerobot_safernav.policies.vint.modeling_vint import ViNTPolicy  # noqa: E402

H, W = schema.DEFAULT_IMAGE_SIZE


def synthetic_batch(batch: int, window: int = 26) -> dict[str, torch.Tensor]:
    masks = torch.ones(batch, window, 1, H, W)
    masks[:, :, :, 40:, 10:35] = 0.0
    return {
        schema.IMAGE_KEY: torch.randn(batch, window, 3, H, W),
        schema.MASK_KEY: masks,
        f"{schema.IMAGE_KEY}_is_pad": torch.zeros(batch, window, dtype=torch.bool),
        schema.ACTION_KEY: torch.randn(batch, 1, 20) * 0.05,
        "episode_index": torch.arange(batch),
    }


def training_step_seconds(policy, batch, repeats: int) -> float:
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    policy.train()

    def step():
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return median_seconds(step, repeats)


def select_action_ms(policy, repeats: int, size: tuple[int, int] = (H, W)) -> float:
    policy.eval()
    policy.reset()
    obs = {
        schema.IMAGE_KEY: torch.randn(1, 3, *size),
        schema.MASK_KEY: torch.ones(1, 1, *size),
        schema.GOAL_IMAGE_KEY: torch.randn(1, 3, *size),
    }
    return 1000 * median_seconds(lambda: policy.select_action(obs), repeats, warmup=2)


def loading_samples_per_second(root: Path, window: list[int], samples: int) -> float:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    keys = [schema.IMAGE_KEY, schema.MASK_KEY]
    dataset = LeRobotDataset(
        "local/bench", root=root, delta_timestamps={k: [i / schema.DEFAULT_FPS for i in window] for k in keys}
    )
    dataset[0]
    start = time.perf_counter()
    for i in range(samples):
        dataset[(i * 7) % len(dataset)]
    return samples / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument(
        "--latency-repeats", type=int, default=10, help="select_action calls timed per policy"
    )
    parser.add_argument("--loader-samples", type=int, default=20, help="windows loaded per window length")
    args = parse_args_with_tiny(
        parser, {"threads": 1, "batch": 1, "steps": 1, "latency_repeats": 1, "loader_samples": 2}
    )
    torch.set_num_threads(args.threads)
    inputs, outputs = schema.policy_features()
    torch.manual_seed(0)
    # random weights are fine for timing (the refusal guards training runs)
    frozen = SaferNavPolicy(
        SaferNavConfig(
            device="cpu", input_features=inputs, output_features=outputs, allow_random_backbone=True
        )
    )
    trainable = SaferNavPolicy(
        SaferNavConfig(
            device="cpu",
            input_features=inputs,
            output_features=outputs,
            freeze_backbone=False,
            cpu_threads=args.threads,
        )
    )
    vint_inputs, _ = schema.policy_features(with_mask=False)
    vint = ViNTPolicy(
        ViNTConfig(
            device="cpu", input_features=vint_inputs, output_features=outputs, cpu_threads=args.threads
        )
    )
    batch = synthetic_batch(args.batch)

    total = sum(p.numel() for p in frozen.parameters())
    n_trainable = sum(p.numel() for p in frozen.get_optim_params())
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {args.batch}, 64x85")
    print(f"safernav parameters: total {total:,}, trainable {n_trainable:,}")

    t_frozen = training_step_seconds(frozen, batch, args.steps)
    t_full = training_step_seconds(trainable, batch, args.steps)
    print(
        f"training, frozen backbone (paper):  {args.batch / t_frozen:6.2f} samples/s ({t_frozen * 1000:.0f} ms/step)"
    )
    print(
        f"training, trainable backbone:       {args.batch / t_full:6.2f} samples/s ({t_full * 1000:.0f} ms/step)"
    )
    print(f"  ratio frozen / trainable throughput: {t_full / t_frozen:.2f}x")

    nomad_inputs, _ = schema.policy_features(96, 96, with_mask=False)
    nomad = NoMaDPolicy(
        NoMaDConfig(
            device="cpu", input_features=nomad_inputs, output_features=outputs, cpu_threads=args.threads
        )
    )
    repeats = args.latency_repeats
    ms_safernav, ms_vint = select_action_ms(frozen, repeats), select_action_ms(vint, repeats)
    ms_nomad = select_action_ms(nomad, repeats, size=(96, 96))
    print(
        f"select_action latency (batch 1): safernav {ms_safernav:.1f} ms, vint {ms_vint:.1f} ms, nomad "
        f"{ms_nomad:.1f} ms ({nomad.config.num_samples} samples x {nomad.config.num_diffusion_iters} DDPM steps, "
        f"96x96); safernav / vint {ms_safernav / ms_vint:.2f}x, nomad / vint {ms_nomad / ms_vint:.2f}x"
    )

    from lerobot_safernav.sim.datagen import generate_dataset

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "data"
        generate_dataset(
            root,
            "local/bench",
            num_episodes=2,
            obstacles=True,
            layout_kwargs={"length_range": (5.0, 6.0)},
            height=H,  # the policy input, as the README's numbers were measured (the default stores 128x96)
            width=W,
        )
        goal_window = loading_samples_per_second(root, list(range(-5, 21)), args.loader_samples)
        context_only = loading_samples_per_second(root, list(range(-5, 1)), args.loader_samples)
    print(
        f"data loading (image + mask): 26-frame goal window {goal_window:.1f} samples/s, "
        f"6-frame context only {context_only:.1f} samples/s, ratio {context_only / goal_window:.2f}x"
    )


if __name__ == "__main__":
    main()
