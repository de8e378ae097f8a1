"""``safernav-distill-segmenter``: the command line of :mod:`lerobot_safernav.segmentation.distillation`
(parsed and checked before torch is imported).

    safernav-distill-segmenter --dataset ROOT --out OUT [--steps 3000] [--push-to-hub REPO_ID]
"""

from __future__ import annotations

import argparse
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import lerobot_safernav
from lerobot_safernav.cli_errors import add_debug_flag, cli_main
from lerobot_safernav.segmentation.distill_config import DistillConfig, DistillTrainingConfig


def parse_distill_args(
    argv, *, description: str, dataset_help: str, input_size_help: str, defaults
) -> argparse.Namespace:
    """The command line every distillation takes (``safernav-distill-segmenter``, ``safernav-distill-depth``):
    a dataset, an output folder, the training sizes of ``defaults`` (a ``DistillConfig`` or
    ``DepthDistillConfig``); refuses an existing output and sizes below one before any work starts."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--dataset", required=True, help=dataset_help)
    parser.add_argument("--out", required=True, help="output folder (config.json, model.safetensors, card)")
    parser.add_argument("--steps", type=int, default=defaults.steps)
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size)
    parser.add_argument("--lr", type=float, default=defaults.lr)
    parser.add_argument("--eval-every", type=int, default=defaults.eval_every)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--input-size", type=int, nargs=2, metavar=("H", "W"), help=input_size_help)
    parser.add_argument(
        "--val-fraction",
        type=float,
        default=defaults.val_fraction,
        help="held-out share of episodes when the dataset records no validation split",
    )
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    parser.add_argument("--push-to-hub", metavar="REPO_ID", help="also upload the folder to this Hub repo")
    add_debug_flag(parser)
    args = parser.parse_args(argv)
    if Path(args.out).exists() and not args.overwrite:
        raise FileExistsError(f"{Path(args.out)} exists; pass --overwrite to replace it")
    if args.steps < 1 or args.batch_size < 1 or args.eval_every < 1:
        raise ValueError("--steps, --batch-size and --eval-every must be >= 1")
    return args


def run_distillation(
    args: argparse.Namespace,
    defaults: DistillTrainingConfig,
    *,
    load: Callable[[str], dict],
    train: Callable,
    held_out_report: Callable,
    write: Callable,
    summary: Callable[[dict, float], str],
    report_teacher: bool = False,
) -> None:
    """The body of both distillation commands after :func:`parse_distill_args`: the sizes of ``args``
    over ``defaults``, ``load(dataset)``, the held-out split
    (:func:`~lerobot_safernav.segmentation.distillation.held_out_episodes`), ``train(data, train_rows,
    val_rows, config)``, the report (with ``held_out_report(model, data, val_rows, config)``, and the
    data's teacher where ``report_teacher``), ``write(model, report, out, data, val_rows)`` into a fresh
    ``--out``, the line ``summary(held_out, seconds)``, and the upload of ``--push-to-hub``."""
    import numpy as np
    import torch

    from lerobot_safernav.segmentation.distillation import held_out_episodes

    if args.threads:
        torch.set_num_threads(args.threads)
    config = replace(
        defaults,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        eval_every=args.eval_every,
        seed=args.seed,
        input_size=tuple(args.input_size) if args.input_size else defaults.input_size,
        val_fraction=args.val_fraction,
    )
    data = load(args.dataset)
    episodes = sorted(set(data["episode_index"].tolist()))
    val_episodes = held_out_episodes(data["info"], episodes, config.val_fraction)
    if len(val_episodes) in (0, len(episodes)):
        raise ValueError(
            f"{args.dataset}: {len(episodes)} episodes give {len(val_episodes)} held-out ones; "
            "the distillation needs at least one episode on each side"
        )
    is_val = np.isin(data["episode_index"], val_episodes)
    train_rows, val_rows = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    print(f"{len(train_rows)} training frames, {len(val_rows)} held-out frames (episodes {val_episodes})")
    start = time.perf_counter()
    model, history = train(data, train_rows, val_rows, config)
    seconds = time.perf_counter() - start
    report = {
        "dataset": str(args.dataset),
        **({"teacher": data["teacher"]} if report_teacher else {}),
        "input_size": list(model.input_size),
        "val_episodes": val_episodes,
        "config": asdict(config),
        "train_seconds": seconds,
        "held_out": held_out_report(model, data, val_rows, config),
        "history": history,
    }
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    write(model, report, out, data, val_rows)
    print(f"{out}: {summary(report['held_out'], seconds)}")
    if args.push_to_hub:
        from huggingface_hub import create_repo, upload_folder

        create_repo(args.push_to_hub, exist_ok=True)
        upload_folder(repo_id=args.push_to_hub, folder_path=str(out))
        print(f"uploaded {out} to https://huggingface.co/{args.push_to_hub}")


@cli_main("safernav-distill-segmenter")
def main(argv=None) -> None:
    defaults = DistillConfig()
    args = parse_distill_args(
        argv,
        description="Distil a small floor segmenter from a SAFER-Nav dataset's own masks (a CPU stand-in for OneFormer).",
        dataset_help="root of a SAFER-Nav LeRobotDataset with real masks",
        input_size_help="network input (default 64 85: the policy's, where SAFER-Nav reads its masks)",
        defaults=defaults,
    )
    lerobot_safernav.register()
    import numpy as np

    from lerobot_safernav.segmentation.distillation import (
        held_out_report,
        load_pairs,
        plot_curves,
        plot_examples,
        train_floor_segmenter,
        write_folder,
    )

    def write(model, report, out, data, val_rows) -> None:
        write_folder(model, report, out)
        plot_curves(report["history"], out / "curves.png")
        picks = val_rows[np.linspace(0, len(val_rows) - 1, min(6, len(val_rows))).astype(int)]
        plot_examples(model, data, picks, out / "examples.png")

    def summary(m: dict, seconds: float) -> str:
        return (
            f"held-out IoU {m['iou']:.3f}, rho error {m['rho_mae']:.4f}, detection agreement "
            f"{m['detection_agreement']:.3f}, gamma_now error {m['gamma_now_mae']:.4f} ({seconds:.0f} s)"
        )

    run_distillation(
        args,
        defaults,
        load=load_pairs,
        train=train_floor_segmenter,
        held_out_report=held_out_report,
        write=write,
        summary=summary,
        report_teacher=True,
    )


if __name__ == "__main__":
    main()
