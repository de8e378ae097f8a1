"""Training throughput on one CUDA GPU: both policies with bf16 autocast and channels-last inputs, and
the data loader with N workers. Skips cleanly (exit 0) on a machine without CUDA.

    .venv/bin/python bench/bench_train_gpu.py [--batches 64,256] [--steps 20] [--workers 12] [--loader-samples 2000]

Prints samples/s and peak GPU memory per (policy, batch, precision), the loader's samples/s with N
worker processes on a simulated dataset, and what the paper's fine-tune (30 epochs x 145k HuRoN
samples = 4.35 M samples, §4.5) would take at each rate. Target for the record: <= 1 h on one H100,
i.e. >= 1,200 samples/s for ``safernav`` (frozen backbone, tokens cached after the first epoch).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing import parse_args_with_tiny  # noqa: E402  (after the path it is found on)

PAPER_SAMPLES = 30 * 145_000


def step_rate(kind: str, batch: int, steps: int, bf16: bool) -> tuple[float, float]:
    """(samples/s, peak GiB) of forward + backward + AdamW on CUDA."""
    from bench_train import SyntheticEpisode, make_policy

    policy = make_policy(kind).to("cuda").train()
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    episode = SyntheticEpisode(frames=max(600, 30 * batch + 60))
    batches = [
        {k: v.to("cuda", non_blocking=True) for k, v in episode.batch(batch, shift=s % 4).items()}
        for s in range(4)
    ]
    autocast = torch.autocast("cuda", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()

    def one(s: int) -> None:
        with autocast:
            loss, _ = policy.forward(batches[s % len(batches)])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    for s in range(3):  # warm-up: cuDNN autotuning, the token cache's first fill
        one(s)
    torch.cuda.synchronize()
    torch.cuda.reset_peak_memory_stats()
    start = time.perf_counter()
    for s in range(steps):
        one(s)
    torch.cuda.synchronize()
    return batch * steps / (time.perf_counter() - start), torch.cuda.max_memory_allocated() / 2**30


def loader_rate(workers: int, samples: int, batch: int) -> float:
    """Samples/s of LeRobot's DataLoader over the policies' 26-frame window with ``workers`` processes."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_safernav import schema
    from lerobot_safernav.sim.datagen import generate_dataset

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "data"
        generate_dataset(
            root,
            "local/gpu_bench",
            num_episodes=4,
            obstacles=True,
            seed=1,
            frame_stride=4,
            progress=False,
            height=schema.DEFAULT_IMAGE_SIZE[0],  # the policy input (the default stores 128x96)
            width=schema.DEFAULT_IMAGE_SIZE[1],
        )
        window = list(range(-5, 21))
        dataset = LeRobotDataset(
            "local/gpu_bench",
            root=root,
            delta_timestamps={k: [d / 1.0 for d in window] for k in (schema.IMAGE_KEY, schema.MASK_KEY)},
        )
        loader = torch.utils.data.DataLoader(
            dataset,
            batch_size=batch,
            shuffle=True,
            num_workers=workers,
            pin_memory=True,
            persistent_workers=workers > 0,
            prefetch_factor=4 if workers else None,
        )
        seen, start = 0, None
        while seen < samples:
            for item in loader:
                if start is None:
                    start = time.perf_counter()  # after the workers' start-up
                seen += item["index"].shape[0]
                if seen >= samples:
                    break
        return seen / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batches", default="64,256")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--workers", type=int, default=min(12, os.cpu_count() or 1))
    parser.add_argument("--loader-samples", type=int, default=2000)
    args = parse_args_with_tiny(parser, {"batches": "2", "steps": 1, "workers": 0, "loader_samples": 4})
    if not torch.cuda.is_available():
        print("bench_train_gpu: no CUDA device here, nothing to measure (run it on a GPU machine)")
        return
    torch.backends.cudnn.benchmark = True
    print(f"{torch.cuda.get_device_name()}, torch {torch.__version__}, {os.cpu_count()} CPUs")
    print("\npolicy     batch precision  samples/s  peak GiB  paper fine-tune (4.35 M samples)")
    for kind in ("safernav", "vint"):
        for batch in (int(b) for b in args.batches.split(",")):
            for bf16 in (False, True):
                rate, peak = step_rate(kind, batch, args.steps, bf16)
                print(
                    f"{kind:9s} {batch:6d} {'bf16' if bf16 else 'fp32':9s} {rate:10.0f} {peak:9.2f}  {PAPER_SAMPLES / rate / 3600:6.2f} h",
                    flush=True,
                )
    rate = loader_rate(args.workers, args.loader_samples, 64)
    print(
        f"\nloader: {args.workers} workers, 26-frame window of RGB + masks: {rate:.0f} samples/s "
        f"({rate / max(args.workers, 1):.0f} per worker)"
    )


if __name__ == "__main__":
    main()
