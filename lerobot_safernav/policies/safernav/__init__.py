"""The ``safernav`` policy: its configuration, modeling and processor modules."""
