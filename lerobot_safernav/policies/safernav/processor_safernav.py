"""Processors of the ``safernav`` policy: the navigation pipelines (ImageNet-normalized RGB, binary
masks, LeRobot's default steps), see ``processor_navigation``."""

from lerobot_safernav.policies.processor_navigation import make_navigation_pre_post_processors


def make_safernav_pre_post_processors(config, dataset_stats=None, dataset_meta=None):
    """LeRobot's factory hook for ``--policy.type=safernav`` (found by naming convention)."""
    return make_navigation_pre_post_processors(config, dataset_stats)
