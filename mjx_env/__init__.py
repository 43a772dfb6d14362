"""MJX Go1 world (in progress): camera model with deprojection, pure-pursuit path follower."""

from mjx_env.camera import Intrinsics, cam_to_world, camera_pose, d435i, deproject, project
from mjx_env.follower import FollowerConfig, follow

__all__ = [
    "FollowerConfig",
    "Intrinsics",
    "cam_to_world",
    "camera_pose",
    "d435i",
    "deproject",
    "follow",
    "project",
]
