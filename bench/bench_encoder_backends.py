"""The per-step encoder work of the deployment loop on each CPU backend, side by side in one run.

    .venv/bin/python bench/bench_encoder_backends.py [--threads 2] [--candidates 10] [--repeats 30]

A SAFER-Nav control step with incremental encoding runs three EfficientNet-B0 calls: the new frame's
observation encoder (batch 1), its mask encoder (batch 1) and the goal-fusion encoder over the K
candidate nodes (batch K), then the context transformer over the K candidates and the segmentation
tokens' transformer (almost all of its time; the heads are small). This times those calls, at the
policy's 64x85 input with a random-init policy (BatchNorm calibrated, see ``testing.random_policy``), for

* torch float32, channels-last inputs (the Navigator's default);
* torch with bf16 autocast (``NavigatorConfig.encoder_dtype="bfloat16"``);
* ONNX Runtime float32 (``deploy.onnx_encoders``, what ``encoder_backend="onnxruntime"`` runs),

and prints ms per call, the sum per step, each backend's speed-up over torch float32 and the largest
difference of its tokens to torch float32. The variants take turns call by call, so a change of machine
load hits them alike; the load average is printed before and after.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from timing import parse_args_with_tiny  # noqa: E402  (bench/ is the script's folder)

from lerobot_safernav.deploy.onnx_encoders import OnnxEncoders  # noqa: E402
from lerobot_safernav.testing.random_policy import random_policy  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--candidates", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=3)
    args = parse_args_with_tiny(parser, {"threads": 1, "candidates": 2, "repeats": 1, "warmup": 0})
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {args.threads} threads, {os.cpu_count()} CPUs, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    policy = random_policy("safernav", seed=0)
    torch.set_num_threads(args.threads)  # the policy sets its own by the load average (cpu_threads)
    model = policy.model.eval()
    for module in model.modules():
        if hasattr(module, "use_channels_last"):
            module.use_channels_last(True)
    h, w = policy.config.image_height, policy.config.image_width
    g = torch.Generator().manual_seed(0)
    mask = (torch.rand(1, 1, h, w, generator=g) > 0.5).float()
    frame, goals = torch.rand(1, 3, h, w, generator=g), torch.rand(args.candidates, 3, h, w, generator=g)
    k = args.candidates
    with torch.no_grad():
        obs = model.encode_observations(frame).expand(k, policy.config.context_size + 1, -1).contiguous()
        goal_tokens = model.encode_goals(frame.expand(k, -1, -1, -1), goals)
        seg = model.encode_masks(mask)
    inputs = {
        "observation (1 frame)": ("encode_observations", (frame,)),
        "mask (1 frame)": ("encode_masks", (mask,)),
        f"goal fusion ({k} nodes)": ("encode_goals", (frame.expand(k, -1, -1, -1).contiguous(), goals)),
        f"context transformer ({k} nodes)": ("decode", (obs, goal_tokens)),
        "segmentation transformer (1 context)": (
            "refine_masks",
            (seg[None].expand(1, policy.config.context_size + 1, -1, -1).contiguous(),),
        ),
    }

    def torch_call(method, call_args, bf16):
        def run():
            with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                return getattr(model, method)(*call_args).float()

        return run

    variants = {
        name: {
            "torch fp32": torch_call(method, call_args, False),
            "torch bf16 autocast": torch_call(method, call_args, True),
        }
        for name, (method, call_args) in inputs.items()
    }
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["SAFERNAV_ONNX_CACHE"] = tmp  # a fresh export, not a cached one
        onnx = OnnxEncoders(model, h, w, policy.config.context_size + 1, threads=args.threads)
        for name, (method, call_args) in inputs.items():
            variants[name]["onnxruntime fp32"] = lambda m=method, a=call_args: getattr(onnx, m)(*a)

        reference = {name: calls["torch fp32"]() for name, calls in variants.items()}
        times = {name: {v: [] for v in calls} for name, calls in variants.items()}
        for i in range(args.warmup + args.repeats):
            for name, calls in variants.items():
                for variant, fn in calls.items():
                    start = time.perf_counter()
                    fn()
                    if i >= args.warmup:
                        times[name][variant].append(time.perf_counter() - start)
        print(f"\nms per call (median of {args.repeats}), max |token - torch fp32|")
        totals: dict[str, float] = {}
        for name, calls in variants.items():
            print(f"  {name}")
            for variant, fn in calls.items():
                ms = 1000 * statistics.median(times[name][variant])
                totals[variant] = totals.get(variant, 0.0) + ms
                diff = float((fn() - reference[name]).abs().max())
                scale = float(reference[name].abs().max())
                print(f"    {variant:22s} {ms:8.2f} ms   max diff {diff:.1e} (tokens up to {scale:.1f})")
    base = totals["torch fp32"]
    print("\nper control step (the five calls)")
    for variant, ms in totals.items():
        print(f"    {variant:22s} {ms:8.2f} ms   {base / ms:5.2f}x torch fp32")
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
