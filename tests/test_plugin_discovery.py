"""LeRobot's plugin discovery, in process: what ``lerobot-train`` and ``lerobot-eval`` do at start-up
(``register_third_party_plugins``) finds the installed ``lerobot_policy_safernav`` distribution, and its
import registers every policy type. ``test_lerobot_train`` checks the same through the real scripts."""

import logging
import sys

from lerobot.configs.policies import PreTrainedConfig
from lerobot.utils.import_utils import register_third_party_plugins


def test_lerobot_discovers_the_plugin_and_it_registers_every_policy_type(caplog):
    with caplog.at_level(logging.INFO):
        register_third_party_plugins()
    assert "Imported third-party plugin: lerobot_policy_safernav" in caplog.text
    assert "Could not import third-party plugin: lerobot_policy_safernav" not in caplog.text
    assert "lerobot_policy_safernav" in sys.modules
    assert {"safernav", "vint", "nomad", "gnm"} <= set(PreTrainedConfig.get_known_choices())
