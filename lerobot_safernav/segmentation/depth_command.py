"""``safernav-distill-depth``: the command line of :mod:`lerobot_safernav.segmentation.depth_distillation`
(parsed and checked before torch is imported).

    safernav-distill-depth --dataset ROOT --out OUT [--steps 3000] [--push-to-hub REPO_ID]
"""

from __future__ import annotations

import shutil
import time
from dataclasses import asdict
from pathlib import Path

import lerobot_safernav
from lerobot_safernav.cli_errors import cli_main
from lerobot_safernav.segmentation.distill_command import parse_distill_args
from lerobot_safernav.segmentation.distill_config import DepthDistillConfig


@cli_main("safernav-distill-depth")
def main(argv=None) -> None:
    defaults = DepthDistillConfig()
    args = parse_distill_args(
        argv,
        description="Distil a small monocular depth network from a simulated dataset's frames and their "
        "exact depth (camera-only CARE: safernav-sim benchmark --depth distilled:OUT).",
        dataset_help="root of a safernav-sim generate dataset",
        input_size_help="network input (default 64 85)",
        defaults=defaults,
    )
    out = Path(args.out)
    lerobot_safernav.register()
    import numpy as np
    import torch

    from lerobot_safernav.segmentation.depth_distillation import (
        _fmt,
        held_out_report,
        plot_curves,
        render_depth_pairs,
        train_depth_net,
        write_folder,
    )
    from lerobot_safernav.segmentation.distillation import held_out_episodes

    if args.threads:
        torch.set_num_threads(args.threads)
    config = DepthDistillConfig(
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        eval_every=args.eval_every,
        seed=args.seed,
        input_size=tuple(args.input_size) if args.input_size else defaults.input_size,
        val_fraction=args.val_fraction,
    )
    data = render_depth_pairs(args.dataset)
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
    model, history = train_depth_net(data, train_rows, val_rows, config)
    seconds = time.perf_counter() - start
    report = {
        "dataset": str(args.dataset),
        "input_size": list(model.input_size),
        "val_episodes": val_episodes,
        "config": asdict(config),
        "train_seconds": seconds,
        "held_out": held_out_report(model, data, val_rows),
        "history": history,
    }
    if out.exists():
        shutil.rmtree(out)
    write_folder(model, report, out)
    plot_curves(history, out / "curves.png")
    m = report["held_out"]
    print(
        f"{out}: held-out AbsRel {_fmt(m['care_range']['abs_rel'])}, RMSE {_fmt(m['care_range']['rmse'])} m "
        f"within CARE's range; AbsRel {_fmt(m['all']['abs_rel'])}, RMSE {_fmt(m['all']['rmse'])} m over all "
        f"finite pixels; CARE angle error {m['care_angle_mae']:.3f} rad ({seconds:.0f} s)"
    )
    if args.push_to_hub:
        from huggingface_hub import create_repo, upload_folder

        create_repo(args.push_to_hub, exist_ok=True)
        upload_folder(repo_id=args.push_to_hub, folder_path=str(out))
        print(f"uploaded {out} to https://huggingface.co/{args.push_to_hub}")


if __name__ == "__main__":
    main()
