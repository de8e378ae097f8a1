"""Processors of the ``gnm`` policy: the navigation pipelines (``processor_navigation``)."""

from lerobot_safernav.policies.processor_navigation import make_navigation_pre_post_processors


def make_gnm_pre_post_processors(config, dataset_stats=None, dataset_meta=None):
    """LeRobot's factory hook for ``--policy.type=gnm`` (found by naming convention)."""
    return make_navigation_pre_post_processors(config, dataset_stats)
