"""Conversion throughput and storage cost, in one run, on synthetic ViNT trajectory folders.

Measures ``run_conversion`` end to end (read JPEGs, crop, segment, resize, stage, write the
LeRobotDataset) twice: without segmentation (``--segmenter none``) and with the tiny random-init
OneFormer on the CPU, and reports frames/s plus the on-disk bytes per frame of the RGB and mask
columns (compressed parquet column chunks). Usage::

    .venv/bin/python bench/bench_conversion.py [--trajectories 4 --frames 40 --height 120 --width 160 --threads 1]

The default frame size, 120x160, is that of the OXE/LeRobot copy of SACSoN. The tiny OneFormer is
not the 219M-parameter Swin-L: its frames/s is the pipeline's overhead with a model in the loop,
not the paper's segmentation cost (see the segmentation notes for Swin-L CPU/GPU latencies).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import torch
from timing import parse_args_with_tiny

from dataset_conversion.convert import RunOptions, SegmenterOptions, run_conversion
from dataset_conversion.pipeline import FrameOptions
from dataset_conversion.sources import VintTrajectorySource
from lerobot_safernav import schema
from lerobot_safernav.testing.synthetic import demo_vint_tree
from lerobot_safernav.testing.tiny_models import build_tiny_oneformer


def timed_conversion(tree: Path, out: Path, segmenter: str, batch_size: int) -> tuple[float, float, dict]:
    """(wall seconds, CPU seconds of this process, manifest). CPU time is reported too because on a
    shared machine the wall time mostly measures the other jobs."""
    options = RunOptions(
        output=out,
        segmenter=SegmenterOptions(spec=segmenter, device="cpu", batch_size=batch_size),
        frames=FrameOptions(batch_size=batch_size),
        val_fraction=0.1,
        metric_waypoint_spacing=0.255,
    )
    start, cpu_start = time.perf_counter(), time.process_time()
    manifest = run_conversion(VintTrajectorySource(str(tree)), options)
    return time.perf_counter() - start, time.process_time() - cpu_start, manifest


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trajectories", type=int, default=4)
    parser.add_argument("--frames", type=int, default=40, help="frames per trajectory")
    parser.add_argument("--height", type=int, default=120)
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument(
        "--threads", type=int, default=1, help="torch intra-op threads (1 is fastest on a busy CPU)"
    )
    args = parse_args_with_tiny(parser, {"trajectories": 1, "frames": 12, "batch_size": 4})
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="bench_conversion_") as tmp:
        tmp = Path(tmp)
        tree = demo_vint_tree(
            tmp / "tree", args.trajectories, args.frames, height=args.height, width=args.width
        )
        model = build_tiny_oneformer(tmp / "tiny_oneformer")
        runs = (("no segmentation", "none"), ("tiny OneFormer (CPU)", f"oneformer:{model}"))
        # warm-up on one short trajectory: first-use imports (LeRobot's writer, torchcodec: ~10 s) are not throughput
        warm_tree = demo_vint_tree(tmp / "warm_tree", 1, 12, height=args.height, width=args.width, seed=99)
        for label, spec in runs:
            timed_conversion(warm_tree, tmp / f"warm_{label.replace(' ', '_')}", spec, args.batch_size)
        results = {}
        for label, spec in runs:
            results[label] = timed_conversion(tree, tmp / label.replace(" ", "_"), spec, args.batch_size)
    frames = next(iter(results.values()))[2]["totals"]["frames"]
    print(
        f"\nsafernav-convert benchmark: {args.trajectories} trajectories x {args.frames} frames of "
        f"{args.width}x{args.height} JPEG -> {schema.DEFAULT_IMAGE_SIZE[1]}x{schema.DEFAULT_IMAGE_SIZE[0]}, "
        f"torch {torch.__version__}, {args.threads} thread(s), {platform.processor() or platform.machine()}"
    )
    print(f"load average (1 min) after the runs: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(
        f"{'run':<24}{'frames':>8}{'wall s':>9}{'frames/s':>10}{'CPU s':>8}{'frames/CPU-s':>14}{'RGB B/frame':>13}{'mask B/frame':>14}"
    )
    for label, (seconds, cpu, manifest) in results.items():
        bpf = manifest["bytes_per_frame"]
        print(
            f"{label:<24}{frames:>8}{seconds:>9.2f}{frames / seconds:>10.1f}{cpu:>8.2f}{frames / cpu:>14.1f}"
            f"{bpf[schema.IMAGE_KEY]:>13.0f}{bpf[schema.MASK_KEY]:>14.0f}"
        )
    print(
        "(end-to-end wall time after a warm-up, incl. staging and the LeRobotDataset write; "
        "bytes are compressed parquet column chunks)"
    )


if __name__ == "__main__":
    main()
