"""Data loading of the policies' 26-frame window (6 context + 20 goal candidates) per worker process,
for the schema's storage formats, measured side by side on the same simulated episodes.

    .venv/bin/python bench/bench_loader.py [--runs 4] [--samples 200] [--size H W]

* ``png``: RGB and masks as PNG images in parquet (``--storage image``);
* ``video``: both keys as lossless H.264 (``--storage video``: yuv444p, CRF 0, GOP 2, x264 fastdecode);
  the masks come back bit-exact after the 0.5 threshold and RGB within 2/255, checked here;
* ``video-slow``: the same without the fastdecode tuning, to show what it buys. When the schema's video
  settings were chosen (2026-12-15, on the 2-core development VM), fastdecode was recorded as
  decoding 64x85 frames about 2.5x faster for a few percent more bytes.

What a window costs: LeRobot gives every ``observation.*`` key the same delta indices and reads
each key's 26 frames with one query; for image columns ``datasets`` decodes every image column of
those rows for each key's query (its custom-transform path), so a PNG window decodes
2 + 2 x 2 x 26 = 106 images. Video keys are skipped by that query and decoded by timestamp:
2 x 26 = 52 frames (plus two cheap numeric queries for their timestamps). The policy uses 7 RGB
frames and 6 masks of them; the other 39 are the goal candidates of ViNT's goal sampling, drawn in
the policy because LeRobot 0.6.1 has no per-sample or per-key window.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from timing import parse_args_with_tiny


def write(
    root: Path, runs: int, storage: str, fast_decode: bool, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_safernav import schema
    from lerobot_safernav.sim.world.expert import run_expert
    from lerobot_safernav.sim.world.layouts import random_layout

    video = storage == "video"
    kwargs = {}
    if video:
        kwargs["rgb_encoder"] = dataclasses.replace(schema.video_encoder(), fast_decode=int(fast_decode))
    dataset = LeRobotDataset.create(
        "local/loader",
        fps=1,
        features=schema.dataset_features(*size, 0.2, schema.mask_source_record("simulator"), storage),
        root=root,
        use_videos=video,
        image_writer_threads=0,
        **kwargs,
    )
    rgb, masks = [], []
    for run in range(runs):
        rollout = run_expert(
            random_layout(500 + run, obstacles=True, length_range=(10.0, 14.0)),
            "robomaster",
            rng=run,
            height=size[0],
            width=size[1],
        )
        kept = slice(0, None, 4)
        schema.write_episode(
            dataset, rollout.rgb[kept], rollout.traversable[kept], rollout.positions[kept], rollout.yaws[kept]
        )
        rgb.append(rollout.rgb[kept])
        masks.append(rollout.traversable[kept])
    dataset.finalize()
    return np.concatenate(rgb), np.concatenate(masks)


def rate(root: Path, samples: int) -> float:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_safernav import schema

    window = [float(d) for d in range(-5, 21)]
    dataset = LeRobotDataset(
        "local/loader",
        root=root,
        delta_timestamps={schema.IMAGE_KEY: window, schema.MASK_KEY: window},
        return_uint8=True,  # as lerobot-train's make_dataset asks
    )
    rng = np.random.default_rng(0)
    order = rng.integers(0, len(dataset), samples)
    for i in order[:5]:
        dataset[int(i)]
    times = []
    for chunk in np.array_split(order, min(5, samples)):  # no empty chunk (rate 0) when samples < 5
        start = time.perf_counter()
        for i in chunk:
            dataset[int(i)]
        times.append(len(chunk) / (time.perf_counter() - start))
    return statistics.median(times)


def exactness(root: Path, rgb: np.ndarray, masks: np.ndarray) -> tuple[int, float]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_safernav import schema

    dataset = LeRobotDataset("local/loader", root=root)
    wrong, worst = 0, 0.0
    for i in range(0, len(dataset), 3):
        item = dataset[i]
        wrong += int(((item[schema.MASK_KEY][0].numpy() > 0.5) != masks[i]).sum())
        worst = max(
            worst, float(np.abs(item[schema.IMAGE_KEY].permute(1, 2, 0).numpy() * 255 - rgb[i]).max())
        )
    return wrong, worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--size", type=int, nargs=2, default=(64, 85), metavar=("H", "W"), help="frame size")
    args = parse_args_with_tiny(parser, {"runs": 1, "samples": 5})
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    print(f"load average before: {os.getloadavg()}")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, storage, fast in (
            ("png", "image", False),
            ("video", "video", True),
            ("video-slow", "video", False),
        ):
            root = Path(tmp) / name
            started = time.perf_counter()
            rgb, masks = write(root, args.runs, storage, fast, tuple(args.size))
            written = time.perf_counter() - started
            size = sum(f.stat().st_size for f in root.rglob("*") if f.suffix in (".parquet", ".mp4")) / len(
                rgb
            )
            wrong, worst = exactness(root, rgb, masks)
            results[name] = rate(root, args.samples)
            print(
                f"{name:10s} {results[name]:6.1f} samples/s per worker; {size / 1024:5.1f} KiB/frame on disk; written in {written:.0f} s; "
                f"mask pixels wrong: {wrong}; RGB max error {worst:.0f}/255",
                flush=True,
            )
            shutil.rmtree(root)
    print(
        f"frames {args.size[0]}x{args.size[1]}: video / png {results['video'] / results['png']:.2f}x, "
        f"video-slow / png {results['video-slow'] / results['png']:.2f}x"
    )
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
