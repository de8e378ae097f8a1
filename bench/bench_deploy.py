"""CPU cost of the deployment loop, measured side by side in one run.

    .venv/bin/python bench/bench_deploy.py [--threads 2] [--steps 15] [--radius 4] [--full-size-segmenters]
        [--distilled DIR] [--nomad-steps 5]

Prints, at the policy's 64x85 input with a random-init SAFER-Nav policy (BatchNorm calibrated on random
inputs, so activations are O(1) as with trained weights, see ``testing.random_policy``):

1. ms per control step (masks given, so no segmentation), median over ``--steps`` steps after a
   warm-up, with 2r+2 = 10 candidate topomap nodes: the naive step (ViNT's navigate.py: the whole
   network on the candidate batch, re-encoding the 6 frames, the 6 masks and every goal pair) and
   the incremental step with each encoder backend (eager, channels_last, onnxruntime) in float32 and channels-last
   with bf16-autocast encoders, the naive / incremental ratio, and the largest output difference to
   the naive float32 path;
1b. ms per NoMaD control step (random-init, the study's 64x85, same candidates): its 8 trajectories
   sampled for the followed candidate only (navigate.py, the navigator) against for every candidate;
2. ms per segmentation call (``traversable_masks`` on one camera frame, 120x160 by default as ViNT's
   camera and HuRoN's frames, including pre- and post-processing: the label map is computed at the
   camera frame's size, as dataset conversion does) for the distilled floor segmenter
   (``--distilled DIR``, else a random-init one of the same architecture and size) and for tiny
   random-init OneFormer and SegFormer models (built offline) at the
   released ADE20K checkpoints' processor sizes (OneFormer: shortest edge 512 -> 512x682 for a 4:3
   frame; SegFormer-B0: 512x512) and at the tiny models' own 64-px sizes. With
   ``--full-size-segmenters`` also architecture-sized random-init models (OneFormer with the
   default Swin-T config, SegFormer-B0) at 512, which is what a real checkpoint costs;
3. end-to-end ``Navigator.step`` (crop + resize + segmentation + encoding + blending + localization +
   PD) with masks given, with the distilled segmenter (torch float32, bf16 and ONNX Runtime encoders) and with each tiny
   segmenter (and, with ``--full-size-segmenters``, the architecture-sized ones), in ms and Hz.

Timings on a shared machine are noisy: the load average is printed before and after, and the
variants of parts 1 and 3 take turns step by step so a load change hits them alike. Two torch
threads on a 2-vCPU VM collapse (10x slower) as soon as another process runs; ``--threads 1``
measured faster there even when idle.
"""

from __future__ import annotations

import argparse
import copy
import logging
import os
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from timing import median_seconds, parse_args_with_tiny  # noqa: E402  (bench/ is the script's folder)

from lerobot_safernav.deploy.commands import NavigatorConfig  # noqa: E402
from lerobot_safernav.deploy.encoder_cache import (  # noqa: E402
    ENCODER_BACKENDS,
    IncrementalEncoder,
    full_recompute,
)
from lerobot_safernav.deploy.navigation import Topomap  # noqa: E402
from lerobot_safernav.deploy.navigator import Navigator  # noqa: E402
from lerobot_safernav.testing.random_policy import random_policy  # noqa: E402

CAMERA_HW = (120, 160)  # set by --camera
TOPOMAP_NODES = 30
START_NODE = 15  # window start..start+2r+1 stays inside the map


class NaiveEncoder(IncrementalEncoder):
    """ViNT's navigate.py: keep the frames, run the whole network on the window for every candidate.

    ``step_navigators`` calls ``encode_batch`` and ``candidates_batch``: the first only hands back
    placeholder tokens (navigate.py encodes nothing when a frame arrives), the second recomputes all."""

    def encode_batch(self, rgb, masks=None):
        return torch.zeros(rgb.shape[0], 1), None if masks is None else torch.zeros(masks.shape[0], 1, 1)

    def candidates_batch(self, windows, goal_images, followed=None):
        out = []
        for window, goals in zip(windows, goal_images):
            context = torch.stack([f.rgb for f in window])
            masks = torch.stack([f.mask for f in window]) if self.with_masks else None
            out.append(full_recompute(self.model, context, goals, masks, batched=True))
        return out


class EverySampledEncoder(IncrementalEncoder):
    """The incremental encoder that samples NoMaD's trajectories for every candidate node, as the
    navigator did before it sampled for the followed node only (navigate.py's way)."""

    def candidates_batch(self, windows, goal_images, followed=None):
        return super().candidates_batch(windows, goal_images)


def nomad_step_ms(topomap, frames, config: dict, steps: int, warmup: int, threads: int) -> None:
    """Part 1b: NoMaD's control step, sampling for the followed candidate against every candidate."""
    nomad = random_policy("nomad", seed=0)
    torch.set_num_threads(threads)  # the policy sets its own by the load average (cpu_threads)
    navigators = {
        name: Navigator(nomad, topomap, config=NavigatorConfig(**config)) for name in ("every", "followed")
    }
    every = navigators["every"]
    every.encoder = EverySampledEncoder(
        every.model,
        every.config.encoder_backend,
        image_size=(nomad.config.image_height, nomad.config.image_width),
        context_len=nomad.config.context_size + 1,
    )
    candidates = 2 * config["radius"] + 2
    samples = f"{nomad.config.num_samples} samples x {nomad.config.num_diffusion_iters} DDPM steps"
    print(
        f"\n1b. NoMaD control step, {nomad.config.image_height}x{nomad.config.image_width} input, "
        f"{candidates} candidate nodes, {samples} (ms, median of {steps})"
    )
    ms = time_navigators(navigators, frames, steps, warmup, {})
    print(f"   trajectories for every candidate:           {ms['every']:8.1f} ms")
    print(
        f"   for the followed candidate (navigate.py):   {ms['followed']:8.1f} ms   "
        f"every/followed = {ms['every'] / ms['followed']:5.2f}x"
    )


def camera_frames(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (*CAMERA_HW, 3), dtype=np.uint8) for _ in range(n)]


def floor_mask() -> np.ndarray:
    height, width = CAMERA_HW
    mask = np.zeros(CAMERA_HW, dtype=bool)
    mask[height // 2 :] = True
    mask[int(0.8 * height) :, width // 4 : width // 2] = False  # an obstacle, near field
    return mask


def median_ms(samples: list[float]) -> float:
    return 1000.0 * statistics.median(samples)


def time_navigators(navigators: dict, frames, steps: int, warmup: int, masks: dict) -> dict[str, float]:
    """Median ms of a context step for each navigator. The navigators take turns step by step, so a
    change in machine load hits all of them alike; the localization is pinned so every step scores
    2r+2 nodes."""
    times = {name: [] for name in navigators}
    for i in range(warmup + steps):
        for name, navigator in navigators.items():
            navigator.closest_node = min(START_NODE, navigator.goal_node)
            start = time.perf_counter()
            cmd = navigator.step(frames[i % len(frames)], 0.25 * i, mask=masks.get(name))
            elapsed = time.perf_counter() - start
            if not cmd.stepped:
                raise RuntimeError(f"{name}: step {i} did not run the model ({cmd.stopped_reason})")
            if i >= warmup:
                times[name].append(elapsed)
    return {name: median_ms(t) for name, t in times.items()}


def time_calls(fn, repeats: int, warmup: int = 1) -> float:
    return 1000 * median_seconds(fn, repeats, warmup)


def output_difference(policy, navigator: Navigator) -> float:
    window = list(navigator.history)
    goals = navigator.goals.images[:10]
    context, masks = torch.stack([f.rgb for f in window]), torch.stack([f.mask for f in window])
    naive = full_recompute(policy.model, context, goals, masks)
    fast = navigator.encoder.candidates(window, goals)
    return max(
        float((a - b).abs().max())
        for a, b in (
            (naive.distance, fast.distance),
            (naive.action, fast.action),
            (naive.seg_action, fast.seg_action),
        )
    )


def build_segmenters(folder: Path, full_size: bool):
    """{name: (segmenter, {size label: processor size})}."""
    from lerobot_safernav.segmentation.hf import OneFormerSegmenter, SegFormerSegmenter
    from lerobot_safernav.testing.tiny_models import build_tiny_oneformer, build_tiny_segformer

    oneformer_sizes = {
        "512 (ADE ckpt)": {"shortest_edge": 512, "longest_edge": 2048},
        "64 (tiny)": {"shortest_edge": 64, "longest_edge": 128},
    }
    segformer_sizes = {
        "512x512 (ADE ckpt)": {"height": 512, "width": 512},
        "64x64 (tiny)": {"height": 64, "width": 64},
    }
    segmenters = {
        "oneformer tiny": (
            OneFormerSegmenter(str(build_tiny_oneformer(folder / "oneformer")), device="cpu", batch_size=1),
            oneformer_sizes,
        ),
        "segformer tiny": (
            SegFormerSegmenter(str(build_tiny_segformer(folder / "segformer")), device="cpu", batch_size=1),
            segformer_sizes,
        ),
    }
    if full_size:
        from transformers import (
            OneFormerConfig,
            OneFormerForUniversalSegmentation,
            OneFormerImageProcessor,
            SegformerConfig,
            SegformerForSemanticSegmentation,
            SegformerImageProcessor,
        )

        labels = {i: f"ade_{i}" for i in range(150)}
        model = OneFormerForUniversalSegmentation(
            OneFormerConfig(
                num_labels=150, id2label=labels, label2id={v: k for k, v in labels.items()}, is_training=False
            )
        )
        model.save_pretrained(folder / "oneformer_swin_t")
        OneFormerImageProcessor(num_labels=150, ignore_index=255).save_pretrained(folder / "oneformer_swin_t")
        model = SegformerForSemanticSegmentation(
            SegformerConfig(num_labels=150, id2label=labels, label2id={v: k for k, v in labels.items()})
        )
        model.save_pretrained(folder / "segformer_b0")
        SegformerImageProcessor().save_pretrained(folder / "segformer_b0")
        segmenters["oneformer Swin-T size"] = (
            OneFormerSegmenter(str(folder / "oneformer_swin_t"), device="cpu", batch_size=1),
            {"512 (ADE ckpt)": oneformer_sizes["512 (ADE ckpt)"]},
        )
        segmenters["segformer B0 size"] = (
            SegFormerSegmenter(str(folder / "segformer_b0"), device="cpu", batch_size=1),
            {"512x512 (ADE ckpt)": segformer_sizes["512x512 (ADE ckpt)"]},
        )
    return segmenters


def distilled_segmenter(folder: str | None, height: int, width: int):
    """The distilled floor segmenter of ``folder`` (safernav-distill-segmenter), else a random-init one at
    the policy's input size: the same network, so the same cost."""
    from lerobot_safernav.segmentation.floor_segmenter import DistilledSegmenter, FloorSegmenterNet

    if folder:
        return DistilledSegmenter(folder, device="cpu", batch_size=1)
    torch.manual_seed(0)
    return DistilledSegmenter(
        "random-init", device="cpu", batch_size=1, model=FloorSegmenterNet(height, width)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=15)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--radius", type=int, default=4)
    parser.add_argument("--seg-repeats", type=int, default=7)
    parser.add_argument("--nomad-steps", type=int, default=5, help="part 1b's steps (each ~2 s sampling all)")
    parser.add_argument("--full-size-segmenters", action="store_true")
    parser.add_argument(
        "--camera", default="120x160", help="camera frame HxW (ViNT's camera_front.yaml and HuRoN: 120x160)"
    )
    parser.add_argument("--skip-segmentation", action="store_true", help="only parts 1 and 1b")
    parser.add_argument(
        "--distilled",
        default=None,
        help="a safernav-distill-segmenter folder (default: random init, same cost)",
    )
    args = parse_args_with_tiny(
        parser,
        {"threads": 1, "steps": 1, "warmup": 1, "radius": 1, "seg_repeats": 1, "nomad_steps": 1},
    )
    global CAMERA_HW
    CAMERA_HW = tuple(int(v) for v in args.camera.lower().split("x"))

    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    # slow segmenters are late on every step by design here; the timings below say by how much
    logging.getLogger("lerobot_safernav.deploy.realtime").setLevel(logging.ERROR)
    print(
        f"torch {torch.__version__}, {args.threads} threads, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}"
    )
    policy = random_policy("safernav", seed=0)
    torch.set_num_threads(args.threads)  # the policy sets its own by the load average (cpu_threads)
    topomap = Topomap(camera_frames(TOPOMAP_NODES, seed=1))
    frames = camera_frames(8, seed=2)
    mask = floor_mask()
    candidates = 2 * args.radius + 2
    config = dict(radius=args.radius, close_threshold=-np.inf, start_node=START_NODE)
    h, w = policy.config.image_height, policy.config.image_width

    print(
        f"\n1. control step, {h}x{w} input, {candidates} candidate nodes, masks given (ms, median of {args.steps})"
    )
    navigators = {"naive": Navigator(policy, topomap, config=NavigatorConfig(**config))}
    navigators["naive"].encoder = NaiveEncoder(policy.model)
    variants = [(backend, "float32") for backend in ENCODER_BACKENDS] + [("channels_last", "bfloat16")]
    for backend, dtype in variants:
        navigators[f"{backend} {dtype}"] = Navigator(
            policy, topomap, config=NavigatorConfig(encoder_backend=backend, encoder_dtype=dtype, **config)
        )
    step_ms = time_navigators(navigators, frames, args.steps, args.warmup, dict.fromkeys(navigators, mask))
    naive_ms = step_ms.pop("naive")
    print(f"   naive (full network per candidate, batched as ViNT): {naive_ms:8.1f} ms")
    incremental = step_ms
    for name, ms in incremental.items():
        diff = output_difference(policy, navigators[name])
        print(
            f"   incremental, {name:22s}:               {ms:8.1f} ms   "
            f"naive/incremental = {naive_ms / ms:5.2f}x   max |diff| vs naive fp32 {diff:.1e} (network units)"
        )

    nomad_step_ms(topomap, frames, config, args.nomad_steps, 1, args.threads)

    if args.skip_segmentation:
        return
    print(
        f"\n2. segmentation call on one {CAMERA_HW[0]}x{CAMERA_HW[1]} frame (ms, median of {args.seg_repeats}; random-init weights)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        segmenters = build_segmenters(Path(tmp), args.full_size_segmenters)
        frame = frames[0]
        seg_ms = {}
        distilled = distilled_segmenter(args.distilled, h, w)
        seg_ms[("distilled", "")] = time_calls(lambda: distilled.traversable_masks([frame]), args.seg_repeats)
        print(
            f"   {'distilled LR-ASPP':22s} at {f'{h}x{w} (its input)':20s}: {seg_ms[('distilled', '')]:8.1f} ms"
        )
        for name, (segmenter, sizes) in segmenters.items():
            for label, size in sizes.items():
                segmenter.processor.size = size

                def segment(segmenter=segmenter):
                    return segmenter.traversable_masks([frame])

                seg_ms[(name, label)] = time_calls(segment, args.seg_repeats)
                print(f"   {name:22s} at {label:20s}: {seg_ms[(name, label)]:8.1f} ms")

        print(f"\n3. end-to-end Navigator.step ({candidates} candidates; ms, median of {args.steps})")
        rows = {
            "masks given, fp32": (None, None, "float32"),
            "distilled, fp32": (distilled, None, "float32"),
            "distilled, bf16 encoders": (distilled, None, "bfloat16"),
            "distilled, onnxruntime encoders": (distilled, None, "onnxruntime"),
        }
        rows.update(
            {
                f"{name} at {label}, fp32": (segmenter, size, "float32")
                for name, (segmenter, sizes) in segmenters.items()
                for label, size in sizes.items()
                if "tiny" in name or args.full_size_segmenters
            }
        )
        for label, (segmenter, size, dtype) in rows.items():
            if size is not None:
                # a segmenter appears at several sizes: give each row its own copy of the processor
                segmenter = copy.copy(segmenter)
                segmenter.processor = copy.deepcopy(segmenter.processor)
                segmenter.processor.size = size
            rows[label] = Navigator(
                policy,
                topomap,
                segmenter,
                config=NavigatorConfig(
                    encoder_backend="onnxruntime" if dtype == "onnxruntime" else "channels_last",
                    encoder_dtype="float32" if dtype == "onnxruntime" else dtype,
                    **config,
                ),
            )
        e2e_ms = time_navigators(rows, frames, args.steps, args.warmup, {"masks given, fp32": mask})
        for label, ms in e2e_ms.items():
            print(f"   {label:48s}: {ms:8.1f} ms = {1000.0 / ms:6.2f} Hz")
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
