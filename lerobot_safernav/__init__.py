"""SAFER-Nav (segmentation-aware fine-tuning of ViNT) as a LeRobot 0.6.1 policy plugin.

Importing the package registers every policy type of ``policies/registry.py`` (``safernav``, ``vint``,
``nomad``, ``gnm``), the custom processor steps and ``--env.type=safernav_corridor``, so that
``lerobot-train --policy.type=safernav``, ``lerobot-eval`` and ``from_pretrained`` work in a fresh
process. It imports no simulator module: ``gym.make`` imports the simulator when an env is made.

The console scripts (``lerobot_safernav_cli``) import the package with that registration deferred, so
that ``--help`` and refused arguments answer without importing torch and LeRobot; they call
:func:`register` when their work starts.
"""

import importlib
import sys

__version__ = "0.1.0"
# name -> the module defining it, imported on first access (the package's __getattr__)
_EXPORTS = {
    "POLICIES": "lerobot_safernav.policies.registry",
    "GNMConfig": "lerobot_safernav.policies.gnm.configuration_gnm",
    "NoMaDConfig": "lerobot_safernav.policies.nomad.configuration_nomad",
    "SaferNavConfig": "lerobot_safernav.policies.safernav.configuration_safernav",
    "ViNTConfig": "lerobot_safernav.policies.vint.configuration_vint",
}
__all__ = list(_EXPORTS)


def register() -> None:
    """Register the policy types, the processor step and ``--env.type=safernav_corridor`` with LeRobot
    (importing the modules that define them; again is a no-op)."""
    from lerobot_safernav.envs import configs  # noqa: F401  (registers --env.type=safernav_corridor)
    from lerobot_safernav.policies import (
        processor_navigation,  # noqa: F401  (registers the processor step)
        registry,  # noqa: F401  (imports and registers every policy type)
    )


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'lerobot_safernav' has no attribute {name!r}")


_launcher = sys.modules.get("lerobot_safernav_cli")
if _launcher is None or not _launcher.registration_deferred():
    register()
