"""Training throughput on this machine, against the encoders' bound, measured side by side in one run.

    .venv/bin/python bench/bench_train.py [--threads 2] [--batch 16] [--repeats 5] [--lerobot-train-steps 60]

1. The bound: EfficientNet-B0 at 64x85 (channels-last fp32, batch 16) forward-only and forward+backward
   images/s; ``safernav`` bound = 1 / (7 forward-only + 6 forward+backward passes) per sample (the
   frozen backbone's 6 observation + 1 goal-fusion passes, the trainable segmentation encoder's 6
   masks), ``vint`` bound = 1 / (7 forward+backward passes).
2. One training step (forward, backward, AdamW) on an in-memory batch, before and after: the first
   version's path (NCHW, every frozen token recomputed) against channels-last with the frozen
   observation tokens cached (steady state: every context token hit; first epoch: ~1 miss per
   sample), the frozen backbone's share of a step, and the loss difference between the two paths.
3. ``lerobot-train`` itself (data loading in the main process, preprocessing, logging included) for
   both policies on a small simulated dataset, from its own ``updt_s`` / ``data_s`` logs.

``--teacher`` measures only the cost of distillation: a ``vint`` training step without and with a
random-init ``gnm`` teacher (``--policy.teacher_path``) labelling every pair, same batch.

It prints the load average before and after: on 2 vCPUs another busy process halves every number.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from timing import median_seconds, parse_args_with_tiny  # noqa: E402  (bench/ is the script's folder)

from lerobot_safernav import schema
from lerobot_safernav.networks.efficientnet import EfficientNetB0

H, W = schema.DEFAULT_IMAGE_SIZE
WINDOW = 26
BIN = Path(sys.executable).parent
# The first version's sampling, which the comparisons of sections 2 and 3 are about.
ONE_PAIR = {"contexts_per_window": 1, "goals_per_context": 1}


def encoder_rates(batch: int, repeats: int, channels_last: bool = True) -> tuple[float, float]:
    """(forward-only, forward+backward) images/s of one EfficientNet-B0 at 64x85."""
    net = EfficientNetB0(in_channels=3).use_channels_last(channels_last)
    x = torch.randn(batch, 3, H, W)
    net.train()
    backward = median_seconds(lambda: net.pooled_features(x).sum().backward(), repeats)
    # Those passes also set the BatchNorm statistics: a fresh network in eval mode shrinks its
    # activations to ~1e-12, and denormal arithmetic then measures a different (slow) computation.
    calibrate(net, x)
    net.eval()
    with torch.no_grad():
        forward = median_seconds(lambda: net.pooled_features(x), repeats)
    return batch / forward, batch / backward


@torch.no_grad()
def calibrate(module: torch.nn.Module, *inputs) -> None:
    """BatchNorm statistics of one batch (see ``testing.random_policy.calibrate_batchnorm``)."""
    norms = [m for m in module.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None
    module.train()
    module.pooled_features(*inputs)
    for m in norms:
        m.momentum = 0.01


class SyntheticEpisode:
    """One synthetic episode; batches are windows sliced from it, as LeRobot builds them."""

    def __init__(self, frames: int = 600, height: int = H, width: int = W) -> None:
        g = torch.Generator().manual_seed(0)
        self.frames = torch.randn(frames, 3, height, width, generator=g)
        self.masks = torch.ones(frames, 1, height, width)
        self.masks[:, :, height * 5 // 8 :, width // 8 : width * 7 // 16] = 0.0
        self.actions = torch.randn(frames, 20, generator=g) * 0.05

    def batch(self, size: int, shift: int = 0, config=None) -> dict[str, torch.Tensor]:
        """Windows 40 frames apart with ``config``'s deltas (default: one context, 26 frames);
        ``shift`` moves them all, so each new shift brings one unseen context frame per window (a
        first epoch's cache misses)."""
        deltas = torch.tensor(config.window_delta_indices() if config else list(range(-5, 21)))
        action_deltas = torch.tensor(config.action_delta_indices if config else [0])
        last = len(self.frames) - 1 - int(deltas.max())
        centres = torch.tensor([10 + shift + 40 * i for i in range(size)]) % last
        slots = (centres[:, None] + deltas[None]).clamp(0, len(self.frames) - 1)
        action_slots = (centres[:, None] + action_deltas[None]).clamp(0, len(self.frames) - 1)
        return {
            schema.IMAGE_KEY: self.frames[slots],
            schema.MASK_KEY: self.masks[slots],
            f"{schema.IMAGE_KEY}_is_pad": torch.zeros(size, len(deltas), dtype=torch.bool),
            schema.ACTION_KEY: self.actions[action_slots],
            "episode_index": torch.arange(size) % 3,
            "index": centres,
        }


def make_policy(kind: str, **overrides):
    """A random-init policy with calibrated BatchNorm statistics (no denormal activations in eval mode)."""
    from lerobot.policies.factory import get_policy_class

    from lerobot_safernav.testing.random_policy import calibrate_batchnorm

    torch.manual_seed(0)
    overrides.setdefault("cpu_threads", torch.get_num_threads())
    size = (96, 96) if kind == "nomad" else (H, W)
    inputs, outputs = schema.policy_features(*size, with_mask=kind == "safernav")
    if kind == "safernav":
        overrides.setdefault("allow_random_backbone", True)
    policy_cls = get_policy_class(kind)
    policy = policy_cls(
        policy_cls.config_class(device="cpu", input_features=inputs, output_features=outputs, **overrides)
    )
    if kind != "nomad":  # GroupNorm: nothing to calibrate
        calibrate_batchnorm(policy.model)
    return policy


def encoder_passes_per_pair(config) -> float:
    """Image-encoder passes per (context, goal) pair of a training step: one goal fusion per pair and
    the window's context frames once (``vint``, ``nomad``: the observation encoder; ``safernav``: the
    segmentation encoder over their masks, the frozen observation tokens being cached). GNM's two
    encoders read the stacked frames of each pair (its early fusion shares nothing between pairs):
    2 passes per pair, plus the segmentation encoder's window frames for SAFER-Nav on GNM."""
    frames = config.context_size + (config.contexts_per_window - 1) * config.context_stride + 1
    per_window = frames / (config.contexts_per_window * config.goals_per_context)
    if config.type == "gnm":
        return 2.0
    if getattr(config, "backbone", "vint") == "gnm":
        return 2 + per_window
    return 1 + per_window


# the policy types of the pair-expansion comparison: (label, type, config overrides)
PAIR_VARIANTS = (
    ("vint", "vint", {}),
    ("safernav", "safernav", {}),
    ("nomad", "nomad", {}),
    ("gnm", "gnm", {}),
    ("safernav on gnm", "safernav", {"backbone": "gnm"}),
)


def pair_expansion_rates(
    windows: int, repeats: int, contexts: int, goals: int, image_encoder: str = "efficientnet-b0"
) -> None:
    """Pairs/s of one training step with one pair per window (the first version's sampling) against
    ``contexts`` x ``goals`` pairs per window, on the same number of windows, per policy type."""
    print(
        f"\npair expansion ({image_encoder}): training step on {windows} windows, 1 x 1 pair per window vs {contexts} x {goals} "
        "(forward + backward + AdamW; safernav's frozen tokens cached, as in a later epoch):"
    )
    for label, kind, overrides in PAIR_VARIANTS:
        rates = []
        for c, g in ((1, 1), (contexts, goals)):
            policy = make_policy(
                kind, contexts_per_window=c, goals_per_context=g, image_encoder=image_encoder, **overrides
            )
            size = (96, 96) if kind == "nomad" else (H, W)
            episode = SyntheticEpisode(height=size[0], width=size[1])
            batch = episode.batch(windows, config=policy.config)
            seconds = step_seconds(policy, lambda _, batch=batch: batch, repeats)
            passes = encoder_passes_per_pair(policy.config)
            rates.append(windows * c * g / seconds)
            print(
                f"  {label:15s} {c} x {g}: {windows * c * g:4d} pairs per step, {seconds:6.2f} s per step, "
                f"{rates[-1]:6.1f} pairs/s, {passes:.2f} encoder passes per pair",
                flush=True,
            )
        print(
            f"  {label:15s} pairs/s, {contexts} x {goals} against 1 x 1: {rates[1] / rates[0]:.2f}x",
            flush=True,
        )


def token_sharing_rates(
    windows: int, repeats: int, contexts: int, goals: int, image_encoder: str = "efficientnet-b0"
) -> None:
    """SAFER-Nav's pairs/s with each context's segmentation tokens shared by its goals (the bridge's
    keys/values and the segmentation-only branch once per context) against one copy of them per pair
    (the layout before), same weights and batch, and the largest loss difference between the two."""
    print(
        f"\nsafernav, segmentation tokens per context vs copied per pair ({image_encoder}, {windows} windows x "
        f"{contexts} x {goals} pairs):"
    )
    for label, overrides in (("on vint", {}), ("on gnm", {"backbone": "gnm"})):
        policy = make_policy(
            "safernav",
            contexts_per_window=contexts,
            goals_per_context=goals,
            image_encoder=image_encoder,
            **overrides,
        )
        batch = SyntheticEpisode().batch(windows, config=policy.config)
        shared = step_seconds(policy, lambda _, batch=batch: batch, repeats)
        # the refined tokens of each context copied to its goals' rows, as the layout before did
        refine = policy.model.refine_masks
        policy.model.refine_masks = lambda tokens, refine=refine: refine(tokens).repeat_interleave(
            goals, dim=0
        )
        copied = step_seconds(policy, lambda _, batch=batch: batch, repeats)
        policy.eval()
        with torch.no_grad():
            loss_copied = policy.forward(batch)[0]
            del policy.model.refine_masks  # the class's method again
            loss_shared = policy.forward(batch)[0]
        pairs = windows * contexts * goals
        print(
            f"  safernav {label}: shared {pairs / shared:6.1f} pairs/s, copied {pairs / copied:6.1f} pairs/s "
            f"({copied / shared:.2f}x); eval loss |diff| = {abs(loss_shared - loss_copied).item():.1e}",
            flush=True,
        )


def teacher_cost(
    windows: int, repeats: int, contexts: int, goals: int, image_encoder: str, teacher_encoder: str = "conv4"
) -> None:
    """Median seconds of a ``vint`` training step without and with a ``gnm`` teacher (``teacher_path``)
    on the same batch, the two steps alternated (so a change in the machine's load hits both), and their
    ratio."""
    from lerobot_safernav.testing.random_policy import random_policy

    with tempfile.TemporaryDirectory() as teacher:
        random_policy("gnm", image_encoder=teacher_encoder).save_pretrained(teacher)
        steps = {}
        for label, extra in (("without", {}), ("with", {"teacher_path": teacher})):
            policy = make_policy(
                "vint",
                contexts_per_window=contexts,
                goals_per_context=goals,
                image_encoder=image_encoder,
                **extra,
            )
            batch = SyntheticEpisode().batch(windows, config=policy.config)
            steps[label] = training_step(policy, lambda _, batch=batch: batch)
        times = {label: [] for label in steps}
        for _ in range(repeats + 1):  # the first round warms up
            for label, step in steps.items():
                start = time.perf_counter()
                step()
                times[label].append(time.perf_counter() - start)
    seconds = {label: statistics.median(t[1:]) for label, t in times.items()}
    print(
        f"\nvint ({image_encoder}), {windows} windows x {contexts} x {goals} pairs: {seconds['without']:.2f} s per "
        f"step without a teacher, {seconds['with']:.2f} s with a {teacher_encoder} gnm teacher "
        f"({seconds['with'] / seconds['without']:.2f}x)",
        flush=True,
    )


def training_step(policy, make_batch):
    """A training step (forward, backward, AdamW) on ``make_batch(step)``, as a function of no argument."""
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    policy.train()
    counter = iter(range(10**9))

    def step():
        batch = make_batch(next(counter))
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return step


def step_seconds(policy, make_batch, repeats: int) -> float:
    """Median seconds of a training step on ``make_batch(step)``."""
    return median_seconds(training_step(policy, make_batch), repeats)


def frozen_share(policy, batch, repeats: int) -> float:
    """Seconds of the frozen backbone's part of a forward, as a share of a whole training step."""
    from lerobot_safernav.policies.modeling_navigation import pair_latent
    from lerobot_safernav.policies.policy_common import training_inputs

    policy.train()
    inputs = training_inputs(batch, policy.config)

    def frozen_part():
        with torch.no_grad():  # as the training step runs the frozen backbone
            return pair_latent(policy.model, inputs, policy.cached_frame_tokens(inputs, batch))

    frozen = median_seconds(frozen_part, repeats)
    return frozen / step_seconds(policy, lambda _: batch, repeats)


def loss_difference(kind: str, batch) -> float:
    old = make_policy(
        kind,
        channels_last=False,
        **ONE_PAIR,
        **({"cache_frozen_tokens": False} if kind == "safernav" else {}),
    ).eval()
    new = make_policy(kind, **ONE_PAIR).eval()
    new.load_state_dict(old.state_dict())
    results = []
    for policy in (old, new):
        torch.manual_seed(0)
        _, info = policy.forward(
            {k: v for k, v in batch.items() if k != "index"} if kind == "vint" else batch
        )
        results.append(info["loss"])
    if kind == "safernav":  # the cached path again, now hitting: still the same loss
        torch.manual_seed(0)
        results.append(new.forward(batch)[1]["loss"])
    return max(abs(r - results[0]) for r in results[1:])


def lerobot_train_rate(
    kind: str, dataset: Path, batch: int, steps: int, threads: int, out: Path
) -> tuple[float, float, float]:
    """(samples/s, update s, data s) from lerobot-train's logs after the first log interval."""
    log_freq = max(steps // 4, 1)
    cmd = [
        str(BIN / "lerobot-train"),
        f"--policy.type={kind}",
        "--dataset.repo_id=local/bench",
        f"--dataset.root={dataset}",
        f"--steps={steps}",
        f"--batch_size={batch}",
        "--num_workers=0",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.metric_waypoint_spacing=0.05",
        f"--output_dir={out}",
        f"--log_freq={log_freq}",
        "--save_freq=1000000",
        "--wandb.enable=false",
    ]
    if kind == "safernav":
        cmd.append("--policy.allow_random_backbone=true")
    cmd += [f"--policy.{key}={value}" for key, value in ONE_PAIR.items()]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": str(threads)}
    result = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600)
    if result.returncode != 0:
        raise RuntimeError(result.stderr[-3000:])
    text = result.stdout + result.stderr
    updates = [float(v) for v in re.findall(r"updt_s:([0-9.]+)", text)][1:]
    datas = [float(v) for v in re.findall(r"data_s:([0-9.]+)", text)][1:]
    update, data = statistics.mean(updates), statistics.mean(datas)
    return batch / (update + data), update, data


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--lerobot-train-steps", type=int, default=60, help="0: skip the lerobot-train runs")
    parser.add_argument("--pairs-only", action="store_true", help="only the pair-expansion comparison")
    parser.add_argument(
        "--token-sharing", action="store_true", help="only safernav's tokens-per-context comparison"
    )
    parser.add_argument(
        "--teacher", action="store_true", help="only vint's step without and with a gnm teacher"
    )
    parser.add_argument("--contexts", type=int, default=8, help="contexts per window of the expanded layout")
    parser.add_argument("--goals", type=int, default=2, help="goals per context of the expanded layout")
    parser.add_argument("--image-encoder", default="efficientnet-b0", help="the policies' image_encoder")
    args = parse_args_with_tiny(
        parser,
        {
            "threads": 1,
            "batch": 1,
            "repeats": 1,
            "lerobot_train_steps": 2,
            "contexts": 2,
            "goals": 1,
            # an encoder with BatchNorm, as the default, so calibrate_batchnorm runs on every type
            "image_encoder": "mobilenet-v3-small",
        },
    )
    torch.set_num_threads(args.threads)
    print(
        f"load average before: {os.getloadavg()}; torch {torch.__version__}, {args.threads} threads, batch {args.batch}"
    )
    if args.teacher:
        teacher_cost(args.batch, args.repeats, args.contexts, args.goals, args.image_encoder)
        print(f"\nload average after: {os.getloadavg()}")
        return
    if args.token_sharing:
        token_sharing_rates(args.batch, args.repeats, args.contexts, args.goals, args.image_encoder)
        print(f"\nload average after: {os.getloadavg()}")
        return
    pair_expansion_rates(args.batch, args.repeats, args.contexts, args.goals, args.image_encoder)
    if args.pairs_only:
        print(f"\nload average after: {os.getloadavg()}")
        return

    fwd, fwd_bwd = encoder_rates(args.batch, args.repeats)
    fwd_nchw, fwd_bwd_nchw = encoder_rates(args.batch, args.repeats, channels_last=False)
    bound = {"safernav": 1 / (7 / fwd + 6 / fwd_bwd), "vint": 1 / (7 / fwd_bwd)}
    print(
        f"\nEfficientNet-B0 64x85, batch {args.batch}: forward {fwd:.0f} img/s (NCHW {fwd_nchw:.0f}), "
        f"forward+backward {fwd_bwd:.0f} img/s (NCHW {fwd_bwd_nchw:.0f})"
    )
    print(f"bound: safernav {bound['safernav']:.1f} samples/s, vint {bound['vint']:.1f} samples/s")

    b = args.batch
    episode = SyntheticEpisode()
    fixed = episode.batch(b)
    warm = lambda _: fixed  # noqa: E731  every context token cached after the first step
    cold = lambda step: episode.batch(b, shift=step + 1)  # noqa: E731  one unseen frame per sample per step
    print("\nin-process training step (forward + backward + AdamW), samples/s:")
    rows = []
    for kind in ("safernav", "vint"):
        old_overrides = {
            "channels_last": False,
            **({"cache_frozen_tokens": False} if kind == "safernav" else {}),
        }
        old = step_seconds(make_policy(kind, **old_overrides, **ONE_PAIR), warm, args.repeats)
        new_policy = make_policy(kind, **ONE_PAIR)
        new = step_seconds(new_policy, warm, args.repeats)
        line = f"  {kind:9s} first version {b / old:6.1f}   now {b / new:6.1f} ({old / new:.2f}x, {b / new / bound[kind]:.2f} of bound)"
        if kind == "safernav":
            first_epoch = step_seconds(new_policy, cold, args.repeats)
            share_old = frozen_share(make_policy(kind, **old_overrides, **ONE_PAIR), fixed, args.repeats)
            share_new = frozen_share(new_policy, fixed, args.repeats)
            line += (
                f"; first epoch {b / first_epoch:.1f} ({b / first_epoch / bound[kind]:.2f} of bound); frozen backbone "
                f"{100 * share_old:.0f} % of a step before, {100 * share_new:.0f} % now"
            )
        rows.append(line)
        print(line, flush=True)
    for kind in ("safernav", "vint"):
        print(
            f"  {kind} loss, first version vs now (same weights, same batch): max |diff| = {loss_difference(kind, fixed):.2e}"
        )

    if args.lerobot_train_steps:
        from lerobot_safernav.sim.datagen import generate_dataset

        with tempfile.TemporaryDirectory() as tmp:
            dataset = Path(tmp) / "data"
            generate_dataset(
                dataset,
                "local/bench",
                num_episodes=3,
                obstacles=True,
                seed=4,
                layout_kwargs={"length_range": (6.0, 8.0)},
                progress=False,
                height=H,  # the policy input, as the README's numbers were measured
                width=W,
            )
            print(
                f"\nlerobot-train, batch {b}, {args.lerobot_train_steps} steps, num_workers=0 (after the first log interval):"
            )
            for kind in ("safernav", "vint"):
                rate, update, data = lerobot_train_rate(
                    kind, dataset, b, args.lerobot_train_steps, args.threads, Path(tmp) / kind
                )
                print(
                    f"  {kind:9s} {rate:6.1f} samples/s = {rate / bound[kind]:.2f} of bound (update {update:.2f} s, data {data:.2f} s per step)",
                    flush=True,
                )
    print(f"\nload average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
