"""Processors of the ``nomad`` policy: the navigation pipelines (``processor_navigation``), which
resize RGB to NoMaD's 96x96 and normalize it with ImageNet's statistics, as NoMaD's transforms do."""

from lerobot_safernav.policies.processor_navigation import make_navigation_pre_post_processors


def make_nomad_pre_post_processors(config, dataset_stats=None, dataset_meta=None):
    """LeRobot's factory hook for ``--policy.type=nomad`` (found by naming convention)."""
    return make_navigation_pre_post_processors(config, dataset_stats)
