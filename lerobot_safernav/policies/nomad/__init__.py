"""The ``nomad`` policy: its configuration, modeling and processor modules."""
