"""Start-up of the console scripts: wall time of ``--help`` and of one refused command line per script,
this tree against a baseline git revision (default ``main``), run side by side in fresh processes.

The baseline is exported with ``git archive`` into a temporary folder; each tree runs with its own
``PYTHONPATH`` and the interpreter of this environment, each script started as its console-script
wrapper starts it (the ``[project.scripts]`` entry of that tree's pyproject.toml). The runs of both
trees alternate, so that both see the same machine load; the load average is printed before and after.
A refusal must give the same error text in both trees.

    python bench/bench_cli_startup.py [--baseline main] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = (
    "import importlib, sys; module, _, name = sys.argv[1].partition(':'); "
    "sys.argv = [sys.argv[2], *sys.argv[3:]]; sys.exit(getattr(importlib.import_module(module), name)())"
)


def refusals(work: Path) -> dict[str, list[str]]:
    """One command line per script that is refused before any work: an existing output folder, a
    missing input file, a bad option value."""
    existing = work / "existing"
    existing.mkdir(exist_ok=True)
    missing = work / "missing"
    return {
        "safernav-convert": ["vint", str(work), "-o", str(existing), "--segmenter", "none"],
        "safernav-sim": [
            "generate",
            "--root",
            str(missing),
            "--repo-id",
            "a/b",
            "--episodes",
            "1",
            "--frame-stride",
            "3",
        ],
        "safernav-import-vint": [str(missing / "vint.pth"), str(work / "out")],
        "safernav-replay": ["--policy", str(missing), "--frames", str(work), "--out", str(work / "out")],
        "safernav-topomap": [str(work / "topomap"), "--images", str(missing)],
        "safernav-distill-segmenter": ["--dataset", str(missing), "--out", str(existing)],
    }


def scripts_of(tree: Path) -> dict[str, str]:
    declared = tomllib.loads((tree / "pyproject.toml").read_text())["project"]["scripts"]
    return {name: value for name, value in declared.items() if name.startswith("safernav-")}


def run_once(tree: Path, entry: str, name: str, args: list[str], cwd: Path) -> tuple[float, int, str]:
    env = {**os.environ, "PYTHONPATH": str(tree), "HF_HUB_OFFLINE": "1"}
    start = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", LAUNCH, entry, name, *args], cwd=cwd, env=env, capture_output=True, text=True
    )
    seconds = time.perf_counter() - start
    error = out.stderr.strip().splitlines()[-1] if out.stderr.strip() else ""
    return seconds, out.returncode, error


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", default="main", help="git revision to compare with (default main)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per command line and tree (median)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = tmp / "baseline"
        base.mkdir()
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", args.baseline], capture_output=True, check=True
        )
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive.stdout, check=True)
        work = tmp / "work"
        work.mkdir()
        trees = {"baseline": base, "this": ROOT}
        scripts = {label: scripts_of(tree) for label, tree in trees.items()}
        lines = {name: ["--help"] for name in scripts["this"]}
        cases = [(name, "--help", argv) for name, argv in lines.items()]
        cases += [(name, "refusal", argv) for name, argv in refusals(work).items()]
        print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} CPUs)")
        print(
            f"{'script':28s} {'case':8s} {args.baseline + ' [s]':>10s} {'this [s]':>9s} {'ratio':>6s}  same error"
        )
        ratios = []
        for name, case, argv in cases:
            times: dict[str, list[float]] = {label: [] for label in trees}
            errors: dict[str, str] = {}
            for _ in range(args.repeats):
                for label, tree in trees.items():
                    seconds, code, error = run_once(tree, scripts[label][name], name, argv, work)
                    times[label].append(seconds)
                    errors[label] = f"{code}: {error}" if case == "refusal" else str(code)
            old, new = (statistics.median(times[label]) for label in trees)
            ratios.append(old / new)
            same = "yes" if errors["baseline"] == errors["this"] else f"NO: {errors}"
            print(f"{name:28s} {case:8s} {old:10.2f} {new:9.2f} {old / new:6.1f}  {same}")
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print(f"geometric mean speed-up: {statistics.geometric_mean(ratios):.1f}x")


if __name__ == "__main__":
    main()
