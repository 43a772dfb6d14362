"""The Unitree Go1 model (``assets/go1.xml``, primitive geoms, written in this project)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

GO1_XML = Path(__file__).resolve().parent / "assets" / "go1.xml"
LEGS = ("FR", "FL", "RR", "RL")
STAND_JOINTS = np.tile(np.array([0.0, 0.9, -1.8]), 4)  # hip, thigh, calf per leg
STAND_HEIGHT = 0.29  # trunk height of the "stand" keyframe, m


def load_go1_model():
    """-> mujoco.MjModel of the Go1 (keyframe 0 = "stand")."""
    import mujoco

    return mujoco.MjModel.from_xml_path(str(GO1_XML))
