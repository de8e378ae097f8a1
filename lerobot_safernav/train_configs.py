"""The ``lerobot-train --config_path`` files shipped inside the package (``lerobot_safernav/configs/``:
the paper's HuRoN fine-tune ``huron_finetune.yaml``, the demo's ``demo_vint.yaml`` and ``demo.yaml``),
found with ``importlib.resources`` so that they are the same in a checkout and in an installed wheel.
``safernav-sim configs`` prints their folder; ``safernav-sim configs --out DIR`` copies them."""

from __future__ import annotations

import shutil
from importlib.resources import files
from pathlib import Path

CONFIGS_PACKAGE = "lerobot_safernav"
CONFIGS_FOLDER = "configs"


def configs_dir() -> Path:
    """The folder holding the shipped ``*.yaml`` files."""
    return Path(str(files(CONFIGS_PACKAGE).joinpath(CONFIGS_FOLDER)))


def config_files() -> list[Path]:
    """The shipped config files, by name."""
    return sorted(configs_dir().glob("*.yaml"))


def copy_configs(out: str | Path) -> list[Path]:
    """Copy every shipped config into ``out`` (created if missing) and return the copies; an existing
    file of the same name is an error (FileExistsError) and nothing is copied."""
    out = Path(out)
    targets = [(src, out / src.name) for src in config_files()]
    for _, target in targets:
        if target.exists():
            raise FileExistsError(f"{target} exists; choose another --out or remove it")
    out.mkdir(parents=True, exist_ok=True)
    for src, target in targets:
        shutil.copyfile(src, target)
    return [target for _, target in targets]
