"""The console scripts answer ``--help`` and refuse bad command lines before torch, LeRobot or
transformers are imported: each runs here in a fresh process as its console-script wrapper runs it
(the ``[project.scripts]`` entry), and the process reports which of those it loaded."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "lerobot", "transformers", "cv2")
SCRIPTS = {
    name: value
    for name, value in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"].items()
    if name.startswith("safernav-")
}
# --as lists the registry's policy types, plugins' included, and the registry holds their LeRobot configs
NEEDS_THE_REGISTRY_TO_PARSE = {"safernav-import-vint"}
RUN = (
    "import importlib, json, sys\n"
    "module, _, name = sys.argv[1].partition(':')\n"
    "sys.argv = [sys.argv[2], *sys.argv[3:]]\n"
    "try:\n"
    "    code = getattr(importlib.import_module(module), name)()\n"
    "except SystemExit as stop:\n"
    "    code = stop.code\n"
    f"print(json.dumps({{'code': code, 'loaded': [m for m in {HEAVY!r} if m in sys.modules]}}))\n"
)


def run_script(name: str, args: list[str], cwd: Path) -> tuple[dict, str]:
    """(exit code and heavy modules loaded, stderr) of ``name args`` in a fresh process."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HF_HUB_OFFLINE": "1"}
    out = subprocess.run(
        [sys.executable, "-c", RUN, SCRIPTS[name], name, *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr.strip()


@pytest.mark.parametrize("name", sorted(set(SCRIPTS) - NEEDS_THE_REGISTRY_TO_PARSE))
def test_help_imports_no_heavy_library(name, tmp_path):
    result, _ = run_script(name, ["--help"], tmp_path)
    assert result == {"code": 0, "loaded": []}


def test_every_script_is_checked():
    assert sorted(SCRIPTS) == [
        "safernav-convert",
        "safernav-distill-depth",
        "safernav-distill-segmenter",
        "safernav-import-vint",
        "safernav-replay",
        "safernav-sim",
        "safernav-topomap",
    ]
    assert all(value.startswith("lerobot_safernav_cli:") for value in SCRIPTS.values())


def refused(tmp_path: Path) -> list[tuple[str, list[str], str]]:
    existing = tmp_path / "existing"
    existing.mkdir()
    missing = tmp_path / "missing"
    return [
        (
            "safernav-distill-segmenter",
            ["--dataset", str(missing), "--out", str(existing)],
            f"safernav-distill-segmenter: error: {existing} exists; pass --overwrite to replace it",
        ),
        (
            "safernav-convert",
            ["vint", str(tmp_path), "-o", str(existing), "--segmenter", "none"],
            f"safernav-convert: error: {existing} exists; pass --overwrite to replace it",
        ),
        (
            "safernav-convert",
            [
                "vint",
                str(tmp_path),
                "-o",
                str(tmp_path / "new"),
                "--segmenter",
                "none",
                "--image-size",
                "1x1",
            ],
            "safernav-convert: error: --image-size 1x1 is smaller than 85x64",
        ),
        (
            "safernav-convert",
            ["vint", str(missing), "-o", str(tmp_path / "new"), "--segmenter", "none"],
            f"safernav-convert: error: trajectory root '{missing}' is not a folder",
        ),
        (
            "safernav-sim",
            [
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
            "safernav-sim generate: error: argument --frame-stride: invalid choice: 3 (choose from 1, 2, 4)",
        ),
        (
            "safernav-sim",
            ["configs", "--out", str(ROOT / "lerobot_safernav" / "configs")],
            "safernav-sim: error: " + str(ROOT / "lerobot_safernav" / "configs" / "demo.yaml") + " exists",
        ),
        (
            "safernav-topomap",
            [str(tmp_path / "topomap"), "--images", str(missing)],
            f"safernav-topomap: error: image folder '{missing}' does not exist",
        ),
    ]


def test_refusals_import_no_heavy_library(tmp_path):
    for name, args, error in refused(tmp_path):
        result, stderr = run_script(name, args, tmp_path)
        assert result == {"code": 2, "loaded": []}, (name, args, stderr)
        assert stderr.splitlines()[-1].startswith(error), (name, args, stderr)
