"""SAFER-Nav (segmentation-aware fine-tuning of ViNT) as a LeRobot 0.6.1 policy plugin.

Importing the package registers every policy type of ``policies/registry.py`` (``safernav``, ``vint``,
``nomad``, ``gnm``), the custom processor steps and ``--env.type=safernav_corridor``, so that
``lerobot-train --policy.type=safernav``, ``lerobot-eval`` and ``from_pretrained`` work in a fresh
process. It imports no simulator module: ``gym.make`` imports the simulator when an env is made.
"""

from lerobot_safernav.envs import configs as env_configs  # noqa: F401  (registers --env.type=safernav_corridor)
from lerobot_safernav.policies import processor_navigation  # noqa: F401  (registers the processor step)
from lerobot_safernav.policies.gnm.configuration_gnm import GNMConfig
from lerobot_safernav.policies.nomad.configuration_nomad import NoMaDConfig
from lerobot_safernav.policies.registry import POLICIES
from lerobot_safernav.policies.safernav.configuration_safernav import SaferNavConfig
from lerobot_safernav.policies.vint.configuration_vint import ViNTConfig

__all__ = ["POLICIES", "GNMConfig", "NoMaDConfig", "SaferNavConfig", "ViNTConfig"]
__version__ = "0.1.0"
