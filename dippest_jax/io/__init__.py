"""Checkpoints (``checkpoint``), the torch-checkpoint converter (``convert``) and image files and
overlays (``viz``). Imports the network layer only."""
