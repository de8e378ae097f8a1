"""Start-up of the console scripts: wall time of ``--help`` and of one refused command line per script,
this tree against a baseline git revision (default ``main``), run side by side in fresh processes.

The baseline is exported with ``git archive`` into a temporary folder; each tree runs with its own
``PYTHONPATH`` and the interpreter of this environment, each script started as its console-script
wrapper starts it (the ``[project.scripts]`` entry of that tree's pyproject.toml). The refused
command lines are those of ``tests/test_cli_startup.py`` (``refusal_cases``); each must give its
expected error in this tree, and the table says where the baseline's differs. The runs of both trees
alternate, so that both see the same machine load; the load average is printed before and after.

    python bench/bench_cli_startup.py [--baseline main] [--repeats 3] [--scripts safernav-replay,...]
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
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from test_cli_startup import make_work_folder, refusal_cases  # noqa: E402  (tests/ holds the one list of refusals)

LAUNCH = (
    "import importlib, sys; module, _, name = sys.argv[1].partition(':'); "
    "sys.argv = [sys.argv[2], *sys.argv[3:]]; sys.exit(getattr(importlib.import_module(module), name)())"
)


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
    parser.add_argument("--scripts", default=None, help="comma-separated scripts to time (default: all)")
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
        make_work_folder(work)
        trees = {"baseline": base, "this": ROOT}
        scripts = {label: scripts_of(tree) for label, tree in trees.items()}
        chosen = set(args.scripts.split(",")) if args.scripts else set(scripts["this"])
        cases = [(name, "--help", ["--help"], None) for name in scripts["this"] if name in chosen]
        cases += [(c.script, c.what, c.args, c.error) for c in refusal_cases(work) if c.script in chosen]
        print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} CPUs)")
        print(
            f"{'script':27s} {'case':18s} {args.baseline + ' [s]':>10s} {'this [s]':>9s} {'ratio':>6s}  "
            f"baseline's error"
        )
        ratios = []
        for name, case, argv, expected in cases:
            times: dict[str, list[float]] = {label: [] for label in trees}
            results: dict[str, tuple[int, str]] = {}
            for _ in range(args.repeats):
                for label, tree in trees.items():
                    seconds, code, error = run_once(tree, scripts[label][name], name, argv, work)
                    times[label].append(seconds)
                    results[label] = (code, error)
            code, error = results["this"]
            if code != (0 if expected is None else 2) or (expected and not error.startswith(expected)):
                raise SystemExit(f"{name} {case}: exit {code}, {error!r}; expected {expected!r}")
            old, new = (statistics.median(times[label]) for label in trees)
            ratios.append(old / new)
            same = "same" if results["baseline"] == results["this"] else f"differs: {results['baseline']}"
            print(f"{name:27s} {case:18s} {old:10.2f} {new:9.2f} {old / new:6.1f}  {same}")
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print(f"geometric mean speed-up: {statistics.geometric_mean(ratios):.1f}x")


if __name__ == "__main__":
    main()
