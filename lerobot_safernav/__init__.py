"""SAFER-Nav (segmentation-aware fine-tuning of ViNT) as a LeRobot 0.6.1 policy plugin.

Importing the package registers the ``safernav``, ``vint`` and ``nomad`` policy types and the custom processor
steps, so that ``lerobot-train --policy.type=safernav`` and ``from_pretrained`` work in a fresh process.
"""

from lerobot_safernav.envs import configs as env_config  # noqa: F401  (registers --env.type=safernav_corridor; no simulator import)
from lerobot_safernav.policies import processor_navigation  # noqa: F401  (registers the processor step)
from lerobot_safernav.policies.nomad.configuration_nomad import NoMaDConfig
from lerobot_safernav.policies.safernav.configuration_safernav import SaferNavConfig
from lerobot_safernav.policies.vint.configuration_vint import ViNTConfig

__all__ = ["NoMaDConfig", "SaferNavConfig", "ViNTConfig"]
__version__ = "0.1.0"
