"""The navigation policies, one folder per type as LeRobot lays out its own (``policies/<type>/``:
``configuration_<type>``, ``modeling_<type>``, ``processor_<type>``), the base they share
(``configuration_navigation``, ``modeling_navigation``, ``processor_navigation``, ``policy_common``,
``goal_sampling``) and the registry that lists them (``registry``)."""

import sys

BUILT_IN_POLICY_TYPES = ("safernav", "vint", "nomad", "gnm")
"""The types ``registry`` registers, in its order, named here without importing it (it imports LeRobot
and torch) for the command lines that list them (``tests/test_cli_startup.py`` checks both agree)."""


def policy_types() -> tuple[str, ...]:
    """The registered policy types: the registry's own list once it is imported (a plugin's types
    included), else :data:`BUILT_IN_POLICY_TYPES`, all that a fresh process registers."""
    registry = sys.modules.get("lerobot_safernav.policies.registry")
    return tuple(registry.POLICIES) if registry is not None else BUILT_IN_POLICY_TYPES
