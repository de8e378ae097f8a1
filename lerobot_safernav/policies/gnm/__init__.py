"""The ``gnm`` policy: its configuration, modeling and processor modules."""
