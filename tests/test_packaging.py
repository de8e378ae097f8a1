"""The built wheel, installed into a fresh environment: it ships the ``lerobot-train --config_path``
files (``safernav-sim configs`` finds them there, byte-equal to the checkout's), and the README's
``--config_path=$(safernav-sim configs)/huron_finetune.yaml`` parses as ``lerobot-train`` parses it.

The fresh venv reuses this environment's dependencies (torch, LeRobot, ...) through a ``.pth`` that
adds a folder of links to every entry of this environment's site-packages except the project's own
install (its editable finder and metadata), so that only the wheel provides the project."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DIST = "lerobot_policy_safernav"
# what the wheel is built from: the packages and the files pyproject.toml reads
SOURCES = (
    "pyproject.toml",
    "README.md",
    "lerobot_safernav",
    "lerobot_safernav_cli",
    "lerobot_policy_safernav",
)
SOURCES += ("dataset_conversion",)
SHIPPED_CONFIGS = sorted(p.name for p in (ROOT / "lerobot_safernav" / "configs").glob("*.yaml"))


def _run(command: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    out = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, f"{command} failed:\n{out.stdout}\n{out.stderr}"
    return out


def _link_dependencies(deps: Path) -> None:
    """``deps``: a link to every entry of this environment's site-packages but the project's install."""
    deps.mkdir()
    for site in dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]):
        for entry in Path(site).iterdir():
            own = entry.name.startswith((DIST, f"__editable__.{DIST}", f"__editable___{DIST}"))
            if not own and not (deps / entry.name).exists():
                (deps / entry.name).symlink_to(entry)


@pytest.mark.slow
def test_the_installed_wheel_ships_the_train_configs(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in SOURCES:  # a copy: no build/ or egg-info of an earlier build can leak into the wheel
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(ROOT / name, src / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["HF_HUB_OFFLINE"] = "1"
    build = _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(tmp_path / "whl"),
            ".",
        ],
        src,
        env,
    )
    assert "deprecat" not in (build.stdout + build.stderr).lower(), build.stdout + build.stderr
    (wheel,) = (tmp_path / "whl").glob(f"{DIST}-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        shipped = sorted(
            Path(n).name for n in archive.namelist() if n.startswith("lerobot_safernav/configs/")
        )
        metadata = next(n for n in archive.namelist() if n.endswith(".dist-info/METADATA"))
        assert "License-Expression: MIT" in archive.read(metadata).decode().splitlines()
    assert shipped == SHIPPED_CONFIGS == ["demo.yaml", "demo_vint.yaml", "huron_finetune.yaml"]

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp_path, env)
    python = venv / "bin" / "python"
    site = Path(
        _run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp_path, env
        ).stdout.strip()
    )
    _link_dependencies(tmp_path / "deps")
    (site / "_parent_environment.pth").write_text(
        f"import site; site.addsitedir({str(tmp_path / 'deps')!r})\n"
    )
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(python),
            "install",
            "--no-deps",
            "--no-index",
            str(wheel),
        ],
        tmp_path,
        env,
    )

    folder = Path(_run([str(venv / "bin" / "safernav-sim"), "configs"], tmp_path, env).stdout.strip())
    assert folder == site / "lerobot_safernav" / "configs"
    for name in SHIPPED_CONFIGS:
        assert (folder / name).read_bytes() == (ROOT / "lerobot_safernav" / "configs" / name).read_bytes(), (
            name
        )

    # lerobot-train's own parse (plugin discovery, then parser.wrap) of the README's command line
    parse = (
        "import json, sys\n"
        "from lerobot.configs import parser\n"
        "from lerobot.configs.train import TrainPipelineConfig\n"
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "import lerobot_safernav\n"
        "register_third_party_plugins()\n"
        "@parser.wrap()\n"
        "def parse(cfg: TrainPipelineConfig):\n"
        "    return cfg\n"
        "sys.argv = ['lerobot-train', *sys.argv[1:]]\n"
        "cfg = parse()\n"
        "print(json.dumps({'package': lerobot_safernav.__file__, 'type': cfg.policy.type,\n"
        "    'vint_checkpoint': cfg.policy.vint_checkpoint, 'batch_size': cfg.batch_size, 'steps': cfg.steps}))\n"
    )
    out = _run(
        [
            str(python),
            "-c",
            parse,
            f"--config_path={folder}/huron_finetune.yaml",
            "--policy.vint_checkpoint=vint.safetensors",
        ],
        tmp_path,
        env,
    )
    parsed = json.loads(out.stdout.strip().splitlines()[-1])
    assert parsed == {
        "package": str(site / "lerobot_safernav" / "__init__.py"),
        "type": "safernav",
        "vint_checkpoint": "vint.safetensors",
        "batch_size": 64,
        "steps": 67980,
    }


def test_safernav_sim_configs_prints_the_folder_and_copies_the_files(tmp_path, capsys):
    from lerobot_safernav.sim.cli import main

    main(["configs"])
    assert capsys.readouterr().out == f"{ROOT / 'lerobot_safernav' / 'configs'}\n"
    main(["configs", "--out", str(tmp_path / "mine")])
    copies = capsys.readouterr().out.split()
    assert copies == [str(tmp_path / "mine" / name) for name in SHIPPED_CONFIGS]
    for name in SHIPPED_CONFIGS:
        assert (tmp_path / "mine" / name).read_bytes() == (
            ROOT / "lerobot_safernav" / "configs" / name
        ).read_bytes()
    (tmp_path / "mine" / "demo.yaml").write_text("edited\n")
    with pytest.raises(SystemExit) as stop:
        main(["configs", "--out", str(tmp_path / "mine")])
    assert stop.value.code == 2
    assert capsys.readouterr().err == (
        f"safernav-sim: error: {tmp_path / 'mine' / 'demo.yaml'} exists; choose another --out or remove it "
        "[--debug shows the traceback]\n"
    )
    assert (tmp_path / "mine" / "demo.yaml").read_text() == "edited\n"
