"""``safernav-sim``: generate simulated SAFER-Nav datasets, preview pictures, run the closed-loop benchmark.

    safernav-sim generate --root data/sim_boxes --repo-id local/sim_boxes --episodes 200 --obstacles
    safernav-sim generate --root data/sim_free --repo-id local/sim_free --episodes 200 --no-obstacles
    safernav-sim preview --strip /tmp/sim_strip.png --maps /tmp/sim_maps.png
    safernav-sim benchmark --out outputs/bench --vint <vint ckpt> --safernav <safernav ckpt> --trials 10
    lerobot-train --config_path=$(safernav-sim configs)/huron_finetune.yaml ...   # the shipped configs
    safernav-sim configs --out my_configs                                          # copies to edit

Small benchmark (one robot, TE and CY with the goal 8 m along the route, two trials each, no dynamic
scenarios):
    safernav-sim benchmark --out outputs/bench --vint V --safernav S --robots robomaster --envs te,cy \
        --trials 2 --goal-at-m 8 --dynamic none --stuck-seconds 10 --timeout-factor 2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import lerobot_safernav
from lerobot_safernav.sim.world.camera import ROBOTS

from .. import schema
from ..cli_errors import add_debug_flag, cli_main

BENCHMARK_HELP = "closed-loop trials of checkpoints: the paper's tables, scatter and trajectory plots"


@cli_main("safernav-sim")
def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="safernav-sim", description=__doc__.split("\n")[0])
    add_debug_flag(parser)
    commands = parser.add_subparsers(dest="command", required=True)

    gen = commands.add_parser(
        "generate", help="write expert episodes in random corridors as a LeRobotDataset"
    )
    gen.add_argument("--root", required=True, help="dataset directory (must not exist)")
    gen.add_argument("--repo-id", required=True)
    gen.add_argument("--episodes", type=int, required=True)
    gen.add_argument(
        "--obstacles", action=argparse.BooleanOptionalAction, default=True, help="0-13 boxes per corridor"
    )
    gen.add_argument(
        "--robots",
        "--robot",
        default="robomaster",
        help=f"comma-separated robots the runs cycle through, each with its camera and footprint: some of "
        f"{', '.join(sorted(ROBOTS))} (default %(default)s; all three: one dataset of the three cameras)",
    )
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument(
        "--height",
        type=int,
        default=schema.DEFAULT_STORED_SIZE[0],
        help="stored frame height (default %(default)s: covers vint/safernav's 64 and nomad's 96)",
    )
    gen.add_argument("--width", type=int, default=schema.DEFAULT_STORED_SIZE[1])
    gen.add_argument(
        "--storage",
        choices=schema.STORAGE_FORMATS,
        default=schema.DEFAULT_STORAGE,
        help="frames as PNG (image: exact) or lossless H.264 (video: masks exact, RGB within 2/255, "
        "faster to load: bench/bench_loader.py compares them); default %(default)s",
    )
    gen.add_argument(
        "--phases",
        type=int,
        default=None,
        help="phases of each run kept as episodes, 1..--frame-stride (default all: frame-stride episodes per run)",
    )
    gen.add_argument(
        "--layouts",
        default="random",
        help="comma-separated layouts the runs cycle through: random (default), te, cy "
        "(the benchmark's envs, e.g. te,cy --no-obstacles for held-out data where the gates run)",
    )
    gen.add_argument("--max-steps", type=int, default=None)
    gen.add_argument(
        "--recovery-runs",
        type=int,
        default=0,
        help="recovery episodes after the expert's: the robot veers off (towards the inner wall before a "
        "turn, mostly) within the first --recovery-context frames, then the expert recovers (default 0)",
    )
    gen.add_argument(
        "--recovery-context",
        type=int,
        default=5,
        help="frames the veer fits in: the policies' context size (default %(default)s), never a labelled frame",
    )
    gen.add_argument(
        "--recovery-frames", type=int, default=30, help="frames after the veer (default %(default)s)"
    )
    gen.add_argument(
        "--end-recovery-runs",
        type=int,
        default=0,
        help="recovery episodes whose veer ends 0.5-3 m before the route's end: the expert recovers into "
        "the goal (default 0)",
    )
    gen.add_argument("--min-length", type=float, default=8.0, help="corridor length range [m]")
    gen.add_argument("--max-length", type=float, default=25.0)
    gen.add_argument(
        "--max-turns",
        type=int,
        default=2,
        help="turns of +-90 degrees per random corridor, drawn from 0..N (segments stay >= 3 m)",
    )
    gen.add_argument(
        "--frame-stride",
        type=int,
        default=1,
        choices=[1, 2, 4],
        help="keep every k-th frame of the 4 Hz, 0.05 m/step expert (k phases = k episodes): "
        "4 gives 1 Hz, 0.2 m per step, near HuRoN's 0.255 m",
    )

    preview = commands.add_parser("preview", help="save an RGB|mask|depth strip and top-down maps")
    preview.add_argument("--strip", default="/tmp/sim_strip.png")
    preview.add_argument("--maps", default="/tmp/sim_maps.png")
    preview.add_argument("--seed", type=int, default=0)

    # The benchmark's flags come from the policy registry, which imports LeRobot: built only when the
    # command line runs the benchmark, so that the other commands parse without it.
    if "benchmark" in _positionals(argv):
        add_benchmark_parser(commands)
    else:
        commands.add_parser("benchmark", help=BENCHMARK_HELP)

    configs = commands.add_parser(
        "configs",
        help="print the folder of the shipped lerobot-train --config_path files, or copy them (--out)",
    )
    configs.add_argument(
        "--out", default=None, help="copy them into this folder (created if missing; no file is overwritten)"
    )

    study = commands.add_parser(
        "study",
        help="the paper's comparison in the simulator: data, training, gates, benchmark, report "
        "(every stage resumable)",
    )
    study.add_argument(
        "--scale", choices=["demo", "full"], default="full", help="demo: a pipeline check at toy size"
    )
    study.add_argument(
        "--out", default="results/sim_study", help="small results: tables.md, results.json, plots"
    )
    study.add_argument("--work", default="outputs/sim_study", help="datasets and checkpoints")
    study.add_argument(
        "--stages", default=None, help="comma-separated subset of the stages (default: all, in order)"
    )
    study.add_argument("--redo", default="", help="comma-separated stages to run again although marked done")
    study.add_argument("--threads", type=int, default=2, help="torch threads of training and evaluation")
    study.add_argument("--seed", type=int, default=0)
    study.add_argument(
        "--backbone-checkpoint",
        default=None,
        help="a trained policy folder of the scale's backbone type (full: gnm on conv4) used instead of "
        "training one in stage 'backbone' (then data_free is not made)",
    )

    demo = commands.add_parser(
        "demo",
        help="the committed GNM backbone driving TE and CY, a short SAFER-Nav fine-tune from it and the two "
        "on a few box corridors: report.md with pictures and an MP4 (minutes on 2 CPU cores)",
    )
    demo.add_argument("--out", default="outputs/demo/report", help="report.md, pictures, MP4 (emptied first)")
    demo.add_argument("--work", default="outputs/demo/work", help="dataset and checkpoint (emptied first)")
    demo.add_argument(
        "--backbone",
        default=None,
        help="a gnm (conv4) policy folder; default: the committed results/sim_study/backbone_episode_ends/"
        "pretrained_model_003500",
    )
    demo.add_argument("--steps", type=int, default=None, help="fine-tune steps (default: the demo's 200)")
    demo.add_argument("--corridors", type=int, default=None, help="box corridors compared (default 4)")
    demo.add_argument(
        "--threads",
        type=int,
        default=2,
        help="torch threads of training and evaluation (1 where other processes load the cores: "
        "torch's threads then wait on each other)",
    )

    args = parser.parse_args(argv)
    if args.command == "configs":
        from lerobot_safernav.train_configs import configs_dir, copy_configs

        if args.out is None:
            print(configs_dir())
        else:
            for path in copy_configs(args.out):
                print(path)
        return
    lerobot_safernav.register()
    if args.command == "demo":
        run_demo_command(args)
        return
    if args.command == "benchmark":
        run_benchmark_command(args)
        return
    if args.command == "study":
        import torch

        from lerobot_safernav.sim.evaluation.study import run_study

        torch.set_num_threads(args.threads)
        study = run_study(
            args.scale,
            args.out,
            args.work,
            stages=_names(args.stages) if args.stages else None,
            redo=_names(args.redo),
            threads=args.threads,
            seed=args.seed,
            backbone_checkpoint=args.backbone_checkpoint,
        )
        print(f"study ({args.scale}) done: {study.out}/tables.md")
        return
    if args.command == "generate":
        from .datagen import generate_dataset

        dataset = generate_dataset(
            args.root,
            args.repo_id,
            num_episodes=args.episodes,
            obstacles=args.obstacles,
            robots=tuple(_names(args.robots)),
            seed=args.seed,
            height=args.height,
            width=args.width,
            max_steps=args.max_steps,
            layout_kwargs={"length_range": (args.min_length, args.max_length), "max_turns": args.max_turns},
            frame_stride=args.frame_stride,
            phases=args.phases,
            storage=args.storage,
            layouts=tuple(_names(args.layouts)),
            recovery_runs=args.recovery_runs,
            end_recovery_runs=args.end_recovery_runs,
            recovery_context=args.recovery_context,
            recovery_frames=args.recovery_frames,
        )
        print(f"wrote {dataset.num_episodes} episodes, {dataset.num_frames} frames to {args.root}")
    else:
        from .preview import save_maps, save_strip

        save_strip(args.strip, args.seed)
        save_maps(args.maps, args.seed)
        print(f"wrote {args.strip} and {args.maps}")


def _positionals(argv) -> list[str]:
    """The command line's words that are not options (``sys.argv[1:]`` when ``argv`` is None)."""
    return [a for a in (sys.argv[1:] if argv is None else argv) if not a.startswith("-")]


def run_demo_command(args) -> None:
    import time

    import torch

    from lerobot_safernav.sim.evaluation.demo import DEFAULT_BACKBONE, run_demo
    from lerobot_safernav.sim.evaluation.demo_report import REPORT_FILE

    backbone = args.backbone or DEFAULT_BACKBONE
    if not (Path(backbone) / "config.json").is_file():
        raise SystemExit(f"--backbone {backbone}: no config.json there (not a policy folder)")
    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    demo = run_demo(
        args.out,
        args.work,
        backbone=backbone,
        steps=args.steps,
        corridors=args.corridors,
        threads=args.threads,
    )
    out = demo.out
    video = json.loads(demo.marker("video").read_text())["video"]
    print()
    print(f"demo finished in {(time.perf_counter() - started) / 60:.1f} min")
    print(f"report:   {out / REPORT_FILE}")
    print(f"pictures: {out}/drive/trajectories/ (TE, CY), {out}/random/trajectories/ (box corridors)")
    print(f"video:    {video}")


def _names(text: str) -> list[str]:
    """Comma-separated list; "none" or "" gives []."""
    return [] if text.strip().lower() in ("", "none") else [t.strip() for t in text.split(",") if t.strip()]


def add_benchmark_parser(commands) -> None:
    from lerobot_safernav.sim.evaluation.methods import METHODS, ROLES

    bench = commands.add_parser("benchmark", help=BENCHMARK_HELP)
    bench.add_argument(
        "--out", required=True, help="output folder (tables.md, results.json, scatter.png, trajectories/)"
    )
    for role in ROLES.values():  # every registered policy's checkpoint roles (policies/registry.py)
        bench.add_argument(role.flag, dest=role.name, help=role.help)
    bench.add_argument(
        "--methods",
        default=None,
        help=f"comma-separated subset of: {', '.join(METHODS)} (default: every method whose checkpoint is given)",
    )
    bench.add_argument("--robots", default="robomaster,turtlebot4,locobot")
    bench.add_argument("--envs", default="te,cy")
    bench.add_argument("--trials", type=int, default=10, help="trials per robot x env (the paper: 10)")
    bench.add_argument(
        "--obstacles",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="OOD boxes in TE/CY (the paper's static setting); --no-obstacles: the bare corridors",
    )
    bench.add_argument(
        "--dynamic", default="corner_appear,front_approach", help='dynamic CY scenarios, or "none"'
    )
    bench.add_argument("--dynamic-robots", default="robomaster")
    bench.add_argument("--dynamic-trials", type=int, default=None, help="default: --trials")
    bench.add_argument(
        "--seed", type=int, default=0, help="obstacle layouts and start poses (shared by all methods)"
    )
    own = "; default: each policy's saved config (ViNT's %s)"
    bench.add_argument("--radius", type=int, default=None, help="topomap localization radius" + own % 4)
    bench.add_argument("--close-threshold", type=float, default=None, help="in steps" + own % 3)
    bench.add_argument("--waypoint-index", type=int, default=None, help="controller waypoint" + own % 2)
    bench.add_argument(
        "--topomap-every", type=int, default=6, help="frames between topomap nodes (1.5 s at 4 Hz)"
    )
    bench.add_argument(
        "--goal-at-m", type=float, default=None, help="end the route at the first node this far (short runs)"
    )
    bench.add_argument(
        "--localization",
        choices=["policy", "privileged"],
        default="policy",
        help="policy: ViNT's protocol (the policy's distances pick the node); privileged: the subgoal "
        "from the true route position, as the env gives it to lerobot-eval (tests the action path alone)",
    )
    bench.add_argument("--timeout-factor", type=float, default=3.0, help="timeout = this x the expert's time")
    bench.add_argument(
        "--stuck-seconds", type=float, default=20.0, help="failure after this long without 0.2 m of progress"
    )
    bench.add_argument(
        "--encoder-dtype",
        choices=["float32", "bfloat16"],
        default="float32",
        help="precision of every policy's per-frame and per-goal encoders (bfloat16: autocast, "
        "faster on CPUs with AMX; decoder and heads stay float32)",
    )
    bench.add_argument(
        "--segmenter",
        default=None,
        help="segmenter spec for method safernav-segmenter (SAFER-Nav on masks the navigator computes "
        "from the rendered frames, e.g. distilled:outputs/floor_seg); with --safernav it adds that row",
    )
    bench.add_argument(
        "--depth",
        default=None,
        help="depth network for the camera-only CARE methods (vint/nomad/gnm+care-camera: CARE on the depth "
        "a safernav-distill-depth network estimates from the rendered frames), e.g. distilled:outputs/depth_net; "
        "with --vint / --nomad / --gnm it adds those rows",
    )
    bench.add_argument("--device", default="cpu", help="torch device of the policies (cuda on a GPU)")
    bench.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (0: torch's default); the per-step batches are small, so extra threads "
        "gain little, and on a loaded machine each step then waits for threads on busy cores",
    )
    bench.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes the episodes run in, each with --threads / N torch threads (the results are the "
        "same for any number; 2 uses both cores of a 2-core machine)",
    )
    bench.add_argument("--no-plots", action="store_true", help="tables and JSON only")


def run_benchmark_command(args) -> None:
    from lerobot_safernav.sim.evaluation.benchmark import BenchmarkSettings, run_benchmark
    from lerobot_safernav.sim.evaluation.methods import METHODS, ROLES

    checkpoints = {role: getattr(args, role) for role in ROLES if getattr(args, role)}
    if args.methods is not None:
        methods = _names(args.methods)
    else:
        methods = [
            m
            for m, spec in METHODS.items()
            if spec.checkpoint is not None
            and spec.checkpoint in checkpoints
            and (args.segmenter or not spec.segmented)
            and (args.depth or not spec.camera_depth)
        ]
    if not methods:
        raise SystemExit(
            "nothing to run: give checkpoints (--vint / --safernav / ...) or --methods (e.g. oracle,route)"
        )
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    settings = BenchmarkSettings(
        robots=_names(args.robots),
        envs=_names(args.envs),
        trials=args.trials,
        obstacles=args.obstacles,
        dynamic=_names(args.dynamic),
        dynamic_robots=_names(args.dynamic_robots),
        dynamic_trials=args.dynamic_trials,
        seed=args.seed,
        radius=args.radius,
        close_threshold=args.close_threshold,
        waypoint_index=args.waypoint_index,
        topomap_every=args.topomap_every,
        goal_at_m=args.goal_at_m,
        timeout_factor=args.timeout_factor,
        stuck_seconds=args.stuck_seconds,
        localization=args.localization,
        encoder_dtype=args.encoder_dtype,
        segmenter=args.segmenter,
        depth=args.depth,
        device=args.device,
        plots=not args.no_plots,
        workers=args.workers,
    )
    report = run_benchmark(checkpoints, methods, settings, args.out)
    print()
    print(report.tables)
    print(
        f"wrote {args.out}/tables.md, results.json"
        + ("" if args.no_plots else ", scatter.png, trajectories/")
    )


if __name__ == "__main__":
    main()
