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
from typing import NamedTuple

import pytest

from lerobot_safernav.policies import BUILT_IN_POLICY_TYPES

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "lerobot", "transformers", "cv2")
SCRIPTS = {
    name: value
    for name, value in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"].items()
    if name.startswith("safernav-")
}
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


def run_script(name: str, args: list[str], cwd: Path) -> tuple[dict, str, str]:
    """(exit code and heavy modules loaded, the rest of stdout, stderr) of ``name args`` in a fresh
    process."""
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
    *printed, result = out.stdout.strip().splitlines()
    return json.loads(result), "\n".join(printed), out.stderr.strip()


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_help_imports_no_heavy_library(name, tmp_path):
    result, _, _ = run_script(name, ["--help"], tmp_path)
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


class Refusal(NamedTuple):
    """A command line refused before any work, and the start of its one error line."""

    script: str
    what: str
    args: list[str]
    error: str


def make_work_folder(work: Path) -> None:
    """The files :func:`refusal_cases` names in ``work``: an empty folder, and a policy folder that
    passes the check of its files (empty ones: a refusal before the policy loads never reads them)."""
    (work / "existing").mkdir(parents=True)
    (work / "policy").mkdir()
    for name in ("config.json", "model.safetensors"):
        (work / "policy" / name).touch()


def refusal_cases(work: Path) -> list[Refusal]:
    """The refused command lines that every script must answer before torch loads (this test and
    ``bench/bench_cli_startup.py`` run them, in a ``work`` folder of :func:`make_work_folder`)."""
    existing, policy = work / "existing", work / "policy"
    missing = work / "missing"
    configs = ROOT / "lerobot_safernav" / "configs"
    replay_a_folder = ["--policy", str(policy), "--frames", str(work), "--out", str(work / "out")]
    return [
        Refusal(
            "safernav-distill-segmenter",
            "existing --out",
            ["--dataset", str(missing), "--out", str(existing)],
            f"safernav-distill-segmenter: error: {existing} exists; pass --overwrite to replace it",
        ),
        Refusal(
            "safernav-distill-depth",
            "existing --out",
            ["--dataset", str(missing), "--out", str(existing)],
            f"safernav-distill-depth: error: {existing} exists; pass --overwrite to replace it",
        ),
        Refusal(
            "safernav-convert",
            "existing -o",
            ["vint", str(work), "-o", str(existing), "--segmenter", "none"],
            f"safernav-convert: error: {existing} exists; pass --overwrite to replace it",
        ),
        Refusal(
            "safernav-convert",
            "--image-size 1x1",
            ["vint", str(work), "-o", str(work / "new"), "--segmenter", "none", "--image-size", "1x1"],
            "safernav-convert: error: --image-size 1x1 is smaller than 85x64",
        ),
        Refusal(
            "safernav-convert",
            "missing root",
            ["vint", str(missing), "-o", str(work / "new"), "--segmenter", "none"],
            f"safernav-convert: error: trajectory root '{missing}' is not a folder",
        ),
        Refusal(
            "safernav-sim",
            "--frame-stride 3",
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
        Refusal(
            "safernav-sim",
            "configs exist",
            ["configs", "--out", str(configs)],
            f"safernav-sim: error: {configs / 'demo.yaml'} exists",
        ),
        Refusal(
            "safernav-topomap",
            "missing --images",
            [str(work / "topomap"), "--images", str(missing)],
            f"safernav-topomap: error: image folder '{missing}' does not exist",
        ),
        Refusal(
            "safernav-topomap",
            "missing --dataset",
            [str(work / "topomap"), "--dataset", str(missing)],
            f"safernav-topomap: error: dataset root '{missing}' is not a folder",
        ),
        Refusal(
            "safernav-import-vint",
            "missing source",
            [str(missing / "vint.pth"), str(work / "out")],
            f"safernav-import-vint: error: ViNT checkpoint '{missing / 'vint.pth'}' does not exist",
        ),
        Refusal(
            "safernav-import-vint",
            "missing nomad",
            [str(missing), str(work / "out"), "--as", "nomad"],
            f"safernav-import-vint: error: NoMaD checkpoint '{missing}' does not exist",
        ),
        Refusal(
            "safernav-import-vint",
            "unknown --as",
            [str(missing / "vint.pth"), str(work / "out"), "--as", "vnt"],
            "safernav-import-vint: error: argument --as: invalid choice: 'vnt' (choose from "
            + ", ".join(f"'{kind}'" for kind in (*BUILT_IN_POLICY_TYPES, "safetensors"))
            + ")",
        ),
        Refusal(
            "safernav-replay",
            "missing --policy",
            ["--policy", str(missing), "--frames", str(work), "--out", str(work / "out")],
            f"safernav-replay: error: --policy '{missing}' is neither a folder nor a Hub repo id: check the path",
        ),
        Refusal(
            "safernav-replay",
            "--policy no config",
            ["--policy", str(existing), "--frames", str(work), "--out", str(work / "out")],
            f"safernav-replay: error: {existing} is not a LeRobot policy folder: config.json is missing",
        ),
        Refusal(
            "safernav-replay",
            "missing --frames",
            ["--policy", str(policy), "--frames", str(missing), "--out", str(work / "out")],
            f"safernav-replay: error: image folder '{missing}' does not exist",
        ),
        Refusal(
            "safernav-replay",
            "unknown --segmenter",
            [*replay_a_folder, "--segmenter", "onefromer"],
            "safernav-replay: error: unknown segmenter spec 'onefromer'; expected 'oneformer[:MODEL_ID_OR_DIR]'",
        ),
        Refusal(
            "safernav-replay",
            "missing masks: folder",
            [*replay_a_folder, "--segmenter", f"masks:{missing}"],
            f"safernav-replay: error: segmenter spec 'masks:{missing}': mask folder '{missing}' does not exist",
        ),
        Refusal(
            "safernav-replay",
            "missing --dataset",
            ["--policy", str(policy), "--dataset", str(missing), "--out", str(work / "out")],
            f"safernav-replay: error: dataset root '{missing}' is not a folder",
        ),
    ]


@pytest.mark.parametrize(
    "index", range(len(CASES := refusal_cases(Path("work")))), ids=[f"{c.script} {c.what}" for c in CASES]
)
def test_refusals_import_no_heavy_library(index, tmp_path):
    make_work_folder(tmp_path)
    script, what, args, error = refusal_cases(tmp_path)[index]
    result, _, stderr = run_script(script, args, tmp_path)
    assert result == {"code": 2, "loaded": []}, (script, what, stderr)
    assert stderr.splitlines()[-1].startswith(error), (script, what, stderr)


def test_import_vint_lists_the_registered_policy_types_without_importing_them(tmp_path):
    """``--as`` lists :data:`BUILT_IN_POLICY_TYPES` before the registry is imported: they must be the
    registry's own types, in its order."""
    from lerobot_safernav.policies.registry import POLICIES

    assert tuple(POLICIES) == BUILT_IN_POLICY_TYPES
    result, help_text, _ = run_script("safernav-import-vint", ["--help"], tmp_path)
    assert result == {"code": 0, "loaded": []}
    assert "--as {" + ",".join((*POLICIES, "safetensors")) + "}" in help_text
