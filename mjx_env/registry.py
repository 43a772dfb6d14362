"""Named environments and camera views.

``make_env("kinematic_static_medium", view="robot_eye", resolution=(100, 100))`` returns the
:class:`~mjx_env.kinematic.EnvConfig` of that world; ``reset`` / ``step`` / ``observe`` (or
``make_batched``) of :mod:`mjx_env.kinematic` run it. Names are ``<mode>_<scene preset>``; the
presets are the paper's settings (static / dynamic x low / medium / high density). The
``policy_<preset>`` names give the same world for the ``policy`` locomotion mode: run it with
``mjx_env.legged.make_world(cfg, mjx_env.legged.load_policy(DIR)[0])`` and
:mod:`mjx_env.legged`'s ``reset`` / ``step`` / ``observe`` (same twist interface).

Camera views (the paper's point-of-view study): the mount is in the body frame (x forward, y
left, z up) relative to a base at ``EnvConfig.base_height`` (0.30 m), the pitch is downwards.
"""

from __future__ import annotations

import dataclasses

from mjx_env.camera import d435i
from mjx_env.kinematic import EnvConfig
from mjx_env.scene import PRESETS, make_scene_config

# name -> (mount [3] m, pitch down in degrees)
CAMERA_VIEWS = {
    "robot_eye": ((0.28, 0.0, 0.05), 10.0),  # the Go1 head camera: ~0.35 m above the floor
    "human_eye": ((-0.20, 0.0, 1.35), 30.0),  # ~1.65 m above the floor, behind the robot
    "top_down": ((1.20, 0.0, 2.70), 90.0),  # 3 m above the floor, looking straight down
}
MODES = ("kinematic", "policy")
ENV_NAMES = tuple(f"{m}_{p}" for m in MODES for p in PRESETS)


def with_camera_view(cfg: EnvConfig, view: str) -> EnvConfig:
    """``cfg`` with the camera mounted as in ``view`` (one of ``CAMERA_VIEWS``)."""
    if view not in CAMERA_VIEWS:
        raise ValueError(f"view: expected one of {sorted(CAMERA_VIEWS)}, got {view!r}")
    mount, pitch = CAMERA_VIEWS[view]
    return dataclasses.replace(cfg, camera_mount=mount, camera_pitch_deg=pitch)


def make_env(name: str, view: str = "robot_eye", resolution=(100, 100), **changes) -> EnvConfig:
    """The EnvConfig of a named environment (see ``ENV_NAMES``), camera ``view`` at
    ``resolution`` (W, H), and any other EnvConfig fields in ``changes``."""
    if name not in ENV_NAMES:
        raise ValueError(f"name: unknown environment {name!r}; expected one of {list(ENV_NAMES)}")
    mode, preset = name.split("_", 1)
    w, h = resolution
    cfg = EnvConfig(scene=make_scene_config(preset), camera=d435i(int(w), int(h)))
    return dataclasses.replace(with_camera_view(cfg, view), **changes)
