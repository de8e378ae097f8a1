"""The ``vint`` policy: its configuration, modeling and processor modules."""
