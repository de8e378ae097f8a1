"""``safernav-sim benchmark`` episodes per second in 1 and in 2 worker processes, side by side in one run.

    .venv/bin/python bench/bench_benchmark_workers.py [--trials 2] [--goal-at-m 6] [--workers 2]

The same small benchmark (random-init conv4 GNM and ViNT checkpoints, the study's encoder, each with
and without CARE; one robot in TE and CY, privileged localization, so that the random policies drive
until the timeout instead of claiming the goal at once) runs with ``workers=1`` (in this process) and with
``workers=N`` (spawned processes, each loading the checkpoints and splitting this process's torch
threads); the figures count the whole ``run_benchmark`` call, the pool's start included. It prints
both rates, their ratio, whether the two results.json hold the same episodes (wall times aside), and
the load average before and after: on a machine where other jobs hold cores the ratio falls short of
the worker count.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from timing import parse_args_with_tiny

from lerobot_safernav.sim.evaluation.benchmark import BenchmarkSettings, run_benchmark
from lerobot_safernav.testing.random_policy import random_policy


def episodes(results_json: Path) -> list[dict]:
    """The run's episodes without their wall times (the one field that differs between runs)."""
    return [
        {k: v for k, v in e.items() if k != "wall_time"}
        for e in json.loads(results_json.read_text())["episodes"]
    ]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=2, help="trials per env")
    parser.add_argument("--envs", default="te,cy")
    parser.add_argument("--methods", default="gnm,gnm+care,vint,vint+care")
    parser.add_argument("--goal-at-m", type=float, default=6.0, help="the routes end this far along")
    parser.add_argument("--timeout-factor", type=float, default=1.0)
    parser.add_argument("--workers", type=int, default=2, help="compared with 1")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads (default: the policies' own)"
    )
    tiny = {"trials": 1, "envs": "te", "methods": "gnm,gnm+care", "goal_at_m": 1.5, "timeout_factor": 0.2}
    args = parse_args_with_tiny(parser, tiny, argv)
    methods = args.methods.split(",")
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        checkpoints = {}
        for kind in sorted({m.split("+")[0] for m in methods}):
            config = {"cpu_threads": args.threads} if args.threads else {}
            policy = random_policy(
                kind, seed=0, metric_waypoint_spacing=0.05, image_encoder="conv4", **config
            )
            policy.save_pretrained(tmp / kind)
            checkpoints[kind] = str(tmp / kind)
        rates, runs = {}, {}
        for workers in (1, args.workers):
            settings = BenchmarkSettings(
                robots=["robomaster"],
                envs=args.envs.split(","),
                trials=args.trials,
                dynamic=[],
                goal_at_m=args.goal_at_m,
                timeout_factor=args.timeout_factor,
                localization="privileged",
                plots=False,
                workers=workers,
            )
            start = time.perf_counter()
            report = run_benchmark(checkpoints, methods, settings, tmp / f"workers{workers}")
            rates[workers] = len(report.results) / (time.perf_counter() - start)
            runs[workers] = episodes(tmp / f"workers{workers}" / "results.json")
    load_after = os.getloadavg()
    count = len(runs[1])
    print(f"\n# bench_benchmark_workers: {os.cpu_count()} CPUs, {count} episodes ({', '.join(methods)})")
    for workers, rate in rates.items():
        print(f"workers {workers}: {rate:.3f} episodes/s")
    print(f"workers {args.workers} / workers 1: {rates[args.workers] / rates[1]:.2f}x")
    print(f"same episodes: {'yes' if runs[1] == runs[args.workers] else 'NO'}")
    print(
        f"load average (1/5/15 min) before {' '.join(f'{v:.2f}' for v in load_before)}, "
        f"after {' '.join(f'{v:.2f}' for v in load_after)}"
    )


if __name__ == "__main__":
    main()
