"""bf16 autocast against float32 for SAFER-Nav's segmentation transformer, side by side in one run.

    .venv/bin/python bench/bench_bf16_transformer.py [--threads 2] [--repeats 10]

The transformer over 64 contexts x 24 tokens (d 512, feed-forward 2,048: a 16-window x 4-context
training step) is most of SAFER-Nav's fine-tuning step on ``conv4`` (``results/training/README.md``,
throughput). Its matrix products are the kind bf16 speeds up where the CPU has AVX-512 BF16 or AMX
tiles; the script prints which of those flags this CPU has, the forward+backward time in each dtype,
and the largest output difference.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import torch
from timing import parse_args_with_tiny

from lerobot_safernav.networks.vint_backbone import pre_norm_encoder


def cpu_flags() -> list[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    flags = next(
        (line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), []
    )
    return sorted(f for f in flags if f.startswith(("avx512", "amx")))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--contexts", type=int, default=64, help="contexts of 24 tokens in the batch")
    args = parse_args_with_tiny(parser, {"threads": 1, "repeats": 1, "contexts": 2})
    torch.set_num_threads(args.threads)
    print(f"load average before: {os.getloadavg()}; AVX-512 / AMX flags: {cpu_flags() or 'none'}")
    torch.manual_seed(0)
    encoder = pre_norm_encoder(512, 4, 2, 4, 0.1)
    tokens = torch.randn(args.contexts, 24, 512, requires_grad=True)

    def step(dtype):
        with torch.autocast("cpu", dtype=dtype or torch.bfloat16, enabled=dtype is not None):
            out = encoder(tokens)
        out.float().pow(2).mean().backward()

    seconds = {}
    for name, dtype in (("float32", None), ("bf16 autocast", torch.bfloat16)):
        step(dtype)  # warm-up
        start = time.perf_counter()
        for _ in range(args.repeats):
            step(dtype)
        seconds[name] = (time.perf_counter() - start) / args.repeats
        print(f"  {name:14s} {1000 * seconds[name]:8.1f} ms per forward+backward", flush=True)
    encoder.eval()
    with torch.no_grad():
        reference = encoder(tokens)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = encoder(tokens).float()
    print(
        f"bf16 / float32 time: {seconds['bf16 autocast'] / seconds['float32']:.2f}x; max |output difference| "
        f"{(reference - low).abs().max().item():.3f} (output std {reference.std().item():.3f})"
    )
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
