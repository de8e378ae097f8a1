"""``safernav-distill-depth``: the command line of :mod:`lerobot_safernav.segmentation.depth_distillation`
(parsed and checked before torch is imported).

    safernav-distill-depth --dataset ROOT --out OUT [--steps 3000] [--push-to-hub REPO_ID]
"""

from __future__ import annotations

import lerobot_safernav
from lerobot_safernav.cli_errors import cli_main
from lerobot_safernav.segmentation.distill_command import parse_distill_args, run_distillation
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
    lerobot_safernav.register()
    from lerobot_safernav.segmentation.depth_distillation import (
        _fmt,
        held_out_report,
        plot_curves,
        render_depth_pairs,
        train_depth_net,
        write_folder,
    )

    def write(model, report, out, data, val_rows) -> None:
        write_folder(model, report, out)
        plot_curves(report["history"], out / "curves.png")

    def summary(m: dict, seconds: float) -> str:
        return (
            f"held-out AbsRel {_fmt(m['care_range']['abs_rel'])}, RMSE {_fmt(m['care_range']['rmse'])} m "
            f"within CARE's range; AbsRel {_fmt(m['all']['abs_rel'])}, RMSE {_fmt(m['all']['rmse'])} m over all "
            f"finite pixels; CARE angle error {m['care_angle_mae']:.3f} rad ({seconds:.0f} s)"
        )

    run_distillation(
        args,
        defaults,
        load=render_depth_pairs,
        train=train_depth_net,
        held_out_report=lambda model, data, val_rows, config: held_out_report(model, data, val_rows),
        write=write,
        summary=summary,
    )


if __name__ == "__main__":
    main()
