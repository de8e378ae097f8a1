"""Every script under bench/ runs to its end at ``--tiny`` size (each part at its smallest), in a
subprocess as a user runs it, and prints its ratio lines with positive finite numbers: a refactor of
what a script calls breaks this test, not the next measurement. The numbers of a tiny run measure
nothing, so only their form is checked."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
DIFF = r"[0-9]+(?:\.[0-9]+)?(?:e[+-]?[0-9]+)?"  # a finite number >= 0 (no nan, no inf), e.g. a difference
RATIO = f"({DIFF})x"  # captured: a ratio of two rates or times, which must also be > 0

# script, its arguments, and {regular expression: how many lines match it (None: at least one)}
SCRIPTS = {
    "bench_bf16_transformer": (
        [],
        {rf"bf16 / float32 time: {RATIO}; max \|output difference\| {DIFF}": 1},
    ),
    "bench_sim": (
        [],
        {
            rf"^(?:robomaster|turtlebot4|locobot)\S* +\d+x\d+ +{DIFF} +{DIFF} +{DIFF}$": None,
            rf"^gym env step, (?:TE|CY) \(\d+ boxes\) +{DIFF} +{DIFF} +{DIFF}$": 2,
        },
    ),
    "bench_loader": (
        [],
        {
            r"mask pixels wrong: 0; RGB max error [0-2]/255": 3,
            rf"video / png {RATIO}, video-slow / png {RATIO}": 1,
        },
    ),
    "bench_conversion": (
        [],
        {rf"^(?:no segmentation|tiny OneFormer \(CPU\)) +12 +{DIFF} +{DIFF} +{DIFF} +{DIFF}": 2},
    ),
    "bench_encoder_backends": (
        [],
        {rf"^ +(?:torch fp32|torch bf16 autocast|onnxruntime fp32) +{DIFF} ms +{RATIO} torch fp32$": 3},
    ),
    "bench_policy": (
        [],
        {
            rf"ratio frozen / trainable throughput: {RATIO}": 1,
            rf"safernav / vint {RATIO}, nomad / vint {RATIO}": 1,
            rf"6-frame context only {DIFF} samples/s, ratio {RATIO}": 1,
        },
    ),
    "bench_deploy": (
        [],
        {
            rf"naive/incremental = +{RATIO} +max \|diff\| vs naive fp32 {DIFF}": 4,
            rf"every/followed = +{RATIO}": 1,
            rf": +{DIFF} ms = +{DIFF} Hz$": None,
        },
    ),
    "bench_train": (
        [],
        {
            # the five policy types of the pair-expansion table, safernav on gnm included
            rf"^  (?:vint|safernav|nomad|gnm|safernav on gnm) +pairs/s, 2 x 1 against 1 x 1: {RATIO}$": 5,
            rf"bound: safernav {DIFF} samples/s, vint {DIFF} samples/s": 1,
            rf"first version +{DIFF} +now +{DIFF} \({RATIO}, {DIFF} of bound\)": 2,
            rf"loss, first version vs now .*: max \|diff\| = {DIFF}": 2,
            rf"^  (?:safernav|vint) +{DIFF} samples/s = {DIFF} of bound": 2,  # lerobot-train
        },
    ),
    "bench_train --teacher": (
        ["--teacher"],
        {rf"without a teacher, {DIFF} s with a conv4 gnm teacher \({RATIO}\)$": 1},
    ),
    "bench_benchmark_workers": (
        [],
        {
            rf"^workers [12]: {DIFF} episodes/s$": 2,
            rf"^workers 2 / workers 1: {RATIO}$": 1,
            r"^same episodes: yes$": 1,
            rf"^load average \(1/5/15 min\) before {DIFF} {DIFF} {DIFF}, after {DIFF} {DIFF} {DIFF}$": 1,
        },
    ),
    "bench_train --token-sharing": (
        ["--token-sharing"],
        {rf"safernav on (?:vint|gnm): shared +{DIFF} pairs/s, copied +{DIFF} pairs/s \({RATIO}\)": 2},
    ),
}


def run_script(name: str, args: list[str]) -> str:
    script = ROOT / "bench" / f"{name.split()[0]}.py"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONPATH": str(ROOT)}
    result = subprocess.run(
        [sys.executable, str(script), "--tiny", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=1200,  # a bound for a shared machine: on an idle one each script takes a minute or two
    )
    assert result.returncode == 0, f"{name} exited {result.returncode}:\n{result.stderr[-4000:]}"
    return result.stdout


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SCRIPTS))
def test_bench_script_runs_at_tiny_size_and_prints_its_numbers(name):
    args, patterns = SCRIPTS[name]
    out = run_script(name, args)
    for pattern, count in patterns.items():
        matches = [m for line in out.splitlines() if (m := re.search(pattern, line))]
        assert matches if count is None else len(matches) == count, f"{pattern!r} in:\n{out}"
        for match in matches:
            assert all(float(v) > 0 for v in match.groups()), (match.group(0), out)


@pytest.mark.slow
def test_bench_train_gpu_says_it_skips_without_cuda():
    out = run_script("bench_train_gpu", [])
    if torch.cuda.is_available():
        assert re.search(rf"^loader: 0 workers, .*: {DIFF} samples/s", out, re.M), out
    else:
        assert out.strip() == (
            "bench_train_gpu: no CUDA device here, nothing to measure (run it on a GPU machine)"
        )
