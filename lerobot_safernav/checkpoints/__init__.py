"""Checkpoints in and out: reading ViNT's released files (``vint_checkpoint``), starting policies from
ViNT or NoMaD weights (``vint_import``, ``safernav-import-vint``; ``nomad_import``) and loading a
trained checkpoint as a user would (``check_checkpoint``)."""
