"""MJX Go1 world (in progress): the Go1 model, camera model and deprojection, primitive scenes,
a pure-JAX RGB-D ray caster, the kinematic locomotion mode (``mjx_env.kinematic``), the policy
locomotion mode behind the same twist interface (``mjx_env.legged``, needs brax), and a
pure-pursuit path follower; ``mjx_env.world`` is the one interface (reset / step / observe over
one ``State``) both modes share."""

from mjx_env.camera import Intrinsics, cam_to_world, camera_pose, d435i, deproject, project
from mjx_env.follower import FollowerConfig, follow
from mjx_env.go1 import GO1_XML, load_go1_model
from mjx_env.kinematic import EnvConfig, EnvState, make_batched, observe, reset, step
from mjx_env.render import render
from mjx_env.scene import PRESETS, Scene, SceneConfig, make_scene_config, random_scene

__all__ = [
    "GO1_XML",
    "PRESETS",
    "EnvConfig",
    "EnvState",
    "FollowerConfig",
    "Intrinsics",
    "Scene",
    "SceneConfig",
    "cam_to_world",
    "camera_pose",
    "d435i",
    "deproject",
    "follow",
    "load_go1_model",
    "make_batched",
    "make_scene_config",
    "observe",
    "project",
    "random_scene",
    "render",
    "reset",
    "step",
]
