"""Entry points of the console scripts (``[project.scripts]``).

Each imports its command's module with the registration of ``lerobot_safernav/__init__.py`` deferred,
then runs the module's ``main``: the parser is built from light modules, so ``--help`` and refused
arguments answer before torch, LeRobot or transformers are imported; a command calls
``lerobot_safernav.register()`` (or imports the heavy modules) when its work starts.
"""

from __future__ import annotations

import importlib
from typing import Any

_deferring = False


def registration_deferred() -> bool:
    """True while an entry point imports its command's module (read by ``lerobot_safernav/__init__.py``)."""
    return _deferring


def _launch(module: str) -> Any:
    global _deferring
    _deferring = True
    try:
        main = importlib.import_module(module).main
    finally:
        _deferring = False
    return main()


def _entry_point(module: str, name: str):
    def entry() -> Any:
        return _launch(module)

    entry.__name__ = entry.__qualname__ = name
    entry.command_module = module  # the module whose cli_main-wrapped main runs
    return entry


convert = _entry_point("dataset_conversion.cli", "convert")
sim = _entry_point("lerobot_safernav.sim.cli", "sim")
import_vint = _entry_point("lerobot_safernav.checkpoints.import_command", "import_vint")
replay = _entry_point("lerobot_safernav.deploy.replay", "replay")
topomap = _entry_point("lerobot_safernav.deploy.topomap", "topomap")
distill_segmenter = _entry_point("lerobot_safernav.segmentation.distill_command", "distill_segmenter")
distill_depth = _entry_point("lerobot_safernav.segmentation.depth_command", "distill_depth")
