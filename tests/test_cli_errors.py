"""Item 9/10: every console script prints an expected error as ONE line (what, which file, what to do),
exits with status 2, and shows the traceback instead with ``--debug``."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from dataset_conversion import cli
from lerobot_safernav.cli_errors import run_cli
from lerobot_safernav.testing.synthetic import straight_poses, write_vint_trajectory
from lerobot_safernav.testing.tiny_models import corridor_frames

BIN = Path(sys.executable).parent


PROGRESS_BAR = re.compile(r"\|\s*\d+/\d+ \[")  # tqdm's "| 1/1 [00:00<...]"


def error_line(capsys) -> str:
    """The only line besides progress bars that the script wrote to stderr."""
    lines = [
        line
        for line in capsys.readouterr().err.splitlines()
        if line.strip() and not PROGRESS_BAR.search(line)
    ]
    assert len(lines) == 1, lines
    return lines[0]


def exits_2(main, argv: list[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2


def test_run_cli_one_line_exit_2_and_debug(capsys):
    def main(argv):
        if argv == ["multi"]:
            raise ValueError("config.json: bad value\n  first detail\n  second detail")
        if argv == ["exit"]:
            raise SystemExit("nothing to run: pass --vint")
        if argv == ["bug"]:
            raise TypeError("a bug keeps its traceback")
        raise FileNotFoundError(f"checkpoint '{argv[0]}' does not exist")

    exits_2(lambda a: run_cli(main, a, prog="tool"), ["x.pth"])
    assert (
        error_line(capsys) == "tool: error: checkpoint 'x.pth' does not exist [--debug shows the traceback]"
    )
    exits_2(lambda a: run_cli(main, a, prog="tool"), ["multi"])
    assert error_line(capsys).startswith("tool: error: config.json: bad value (2 more lines with --debug)")
    exits_2(lambda a: run_cli(main, a, prog="tool"), ["exit"])
    assert error_line(capsys).startswith("tool: error: nothing to run: pass --vint")
    with pytest.raises(TypeError):  # not a user error: the traceback stays
        run_cli(main, ["bug"], prog="tool")
    with pytest.raises(FileNotFoundError, match="x.pth"):  # --debug, anywhere: the error itself propagates
        run_cli(main, ["x.pth", "--debug"], prog="tool")
    assert capsys.readouterr().err == ""


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli_tree")
    positions, yaws = straight_poses(12)
    write_vint_trajectory(
        root / "good", "traj_a", corridor_frames(12, height=24, width=32, seed=1), positions, yaws
    )
    write_vint_trajectory(
        root / "short", "traj_s", corridor_frames(6, height=24, width=32, seed=2), positions[:6], yaws[:6]
    )
    return root


def convert_args(root: Path, out: Path, *extra: str) -> list[str]:
    return [
        "vint",
        str(root),
        "-o",
        str(out),
        "--segmenter",
        "none",
        "--val-fraction",
        "0",
        "--image-size",
        "85x64",
        *extra,
    ]


def test_convert_user_errors_are_one_line(tree, tmp_path, capsys):
    missing = tmp_path / "no_such_root"
    exits_2(cli.main, convert_args(missing, tmp_path / "a"))
    assert f"trajectory root '{missing}' is not a folder" in error_line(capsys)

    exits_2(cli.main, convert_args(tree / "good", tmp_path / "b", "--shard", "3/2"))
    assert "shard '3/2': need 0 <= i < n" in error_line(capsys)

    exits_2(cli.main, convert_args(tree / "short", tmp_path / "c"))
    line = error_line(capsys)
    assert line.startswith(
        "safernav-convert: error: no episode was converted from 1 items (1 issues; the first: "
    )
    assert f"{tree / 'short/traj_s'}: too short: 6 frames" in line

    out = tmp_path / "d"
    assert cli.main(convert_args(tree / "good", out, "--keep-staging")) == 0
    capsys.readouterr()
    exits_2(cli.main, convert_args(tree / "good", out))
    assert f"{out} exists; pass --overwrite to replace it" in error_line(capsys)
    exits_2(cli.main, convert_args(tree / "good", out, "--overwrite", "--class-ids", "3"))
    line = error_line(capsys)
    assert f"{out}.staging/run_config.json: staged items were converted with other options" in line
    assert "segmenter.class_ids: staged [3, 13, 29], now [3]" in line and "--restart" in line


def test_uncached_segmenter_model_is_one_line_saying_how_to_get_it(tree, tmp_path, capsys, monkeypatch):
    """Item 10, through the CLI: offline, an id that is not in the cache."""
    import socket

    def refuse(*args, **kwargs):
        raise OSError("network access attempted")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    model = "nonexistent-org/oneformer-not-cached"
    exits_2(cli.main, convert_args(tree / "good", tmp_path / "out", "--segmenter", f"oneformer:{model}"))
    line = error_line(capsys)
    assert f"oneformer model '{model}' is not in the local Hugging Face cache" in line
    assert f"`huggingface-cli download {model}`" in line and f"`hf download {model}`" in line
    assert (
        "--segmenter oneformer:DIR" in line
        and "segformer[:MODEL_ID_OR_DIR]" in line
        and "masks:PNG_FOLDER" in line
    )


def test_sim_and_replay_errors_are_one_line(tmp_path, capsys):
    from lerobot_safernav.deploy.replay import main as replay_main
    from lerobot_safernav.sim.cli import main as sim_main

    exits_2(sim_main, ["benchmark", "--out", str(tmp_path / "bench")])
    assert error_line(capsys).startswith("safernav-sim: error: nothing to run: give checkpoints")
    missing = tmp_path / "no_checkpoint"
    exits_2(
        replay_main, ["--policy", str(missing), "--frames", str(tmp_path), "--out", str(tmp_path / "out")]
    )
    line = error_line(capsys)
    assert str(missing) in line and "check the path" in line


@pytest.mark.slow  # two fresh safernav-convert processes
def test_console_script_exit_status_and_debug_traceback(tmp_path):
    """The installed script, as a user runs it: one line and status 2; --debug: the traceback."""
    missing = tmp_path / "no_such_root"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    command = [
        str(BIN / "safernav-convert"),
        "vint",
        str(missing),
        "-o",
        str(tmp_path / "out"),
        "--segmenter",
        "none",
    ]
    plain = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    assert plain.returncode == 2
    assert plain.stderr.strip().splitlines() == [
        f"safernav-convert: error: trajectory root '{missing}' is not a folder [--debug shows the traceback]"
    ]
    debug = subprocess.run(command + ["--debug"], capture_output=True, text=True, env=env, timeout=300)
    assert debug.returncode == 1
    assert "Traceback (most recent call last)" in debug.stderr
    assert f"FileNotFoundError: trajectory root '{missing}' is not a folder" in debug.stderr


def test_every_console_script_is_wrapped():
    """Every script of pyproject.toml resolves to an entry point of ``lerobot_safernav_cli`` that runs
    a ``main`` wrapped by ``cli_main`` (read from the file, not from the installed metadata, which an
    editable install keeps from its install time)."""
    import importlib
    import tomllib
    from importlib.metadata import EntryPoint

    declared = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    scripts = {
        name: EntryPoint(name, value, "console_scripts")
        for name, value in declared["project"]["scripts"].items()
        if name.startswith("safernav-")
    }
    assert sorted(scripts) == [
        "safernav-convert",
        "safernav-distill-depth",
        "safernav-distill-segmenter",
        "safernav-import-vint",
        "safernav-replay",
        "safernav-sim",
        "safernav-topomap",
    ]
    for entry in scripts.values():
        assert entry.module == "lerobot_safernav_cli", entry.name
        main = importlib.import_module(entry.load().command_module).main
        assert main.__wrapped__ is not None, entry.name  # decorated with cli_errors.cli_main
