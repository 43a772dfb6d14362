"""The policy locomotion mode behind the twist interface (mjx_env.legged), with an untrained
policy: placement at the scene start, one control step per env dt, metrics, failure isolation."""

import dataclasses

import jax
import numpy as np
import pytest

from mjx_env import legged
from mjx_env.camera import d435i
from mjx_env.kinematic import EnvConfig
from mjx_env.scene import make_scene_config


@pytest.fixture(scope="module")
def world():
    cfg = EnvConfig(scene=make_scene_config("static_medium"), camera=d435i(24, 16))
    return legged.make_world(cfg, legged.random_policy(jax.random.key(0)))


def test_reset_places_the_go1_at_the_start_and_steps_advance_time(world):
    reset, step, observe = legged.make_batched(world)
    s = reset(jax.random.split(jax.random.key(1), 2))
    np.testing.assert_allclose(np.asarray(s.pose), np.asarray(s.scene.start), atol=1e-5)
    z = np.asarray(s.task.pipeline_state.qpos)[:, 2]
    assert np.all((z > 0.2) & (z < 0.45))  # standing trunk height
    # env 0: a box around its front-right foot (contact); env 1: no obstacles
    foot = np.asarray(s.task.pipeline_state.geom_xpos)[0, world.task.mj_model.geom("FR_foot").id]
    sc = s.scene
    active = np.zeros(sc.active.shape, bool)
    active[0, 0] = True
    pos = np.asarray(sc.pos).copy()
    pos[0, 0] = [foot[0], foot[1], 0.05]
    size = np.asarray(sc.size).copy()
    size[0, 0] = [0.05, 0.05, 0.05]
    kind = np.asarray(sc.kind).copy()
    kind[0, 0] = 0  # BOX
    s = s.replace(scene=sc.replace(active=active, pos=pos, size=size, kind=kind))
    twist = np.array([[0.5, 0.0, 0.2], [np.nan, 0.0, 0.0]], np.float32)
    for _ in range(3):
        s = step(s, twist)
    np.testing.assert_allclose(np.asarray(s.time), [3 * world.env.dt, 0.0], atol=1e-6)
    assert bool(s.failed[1]) and not bool(s.failed[0])
    assert bool(s.collided[0]) and not bool(s.collided[1])
    assert np.all(np.isfinite(np.asarray(s.pose)))
    np.testing.assert_allclose(np.asarray(s.pose[1]), np.asarray(s.scene.start[1]), atol=1e-5)
    assert np.asarray(s.task.obs)[0, 9:12].tolist() == pytest.approx([0.5, 0.0, 0.2])
    rgb, depth = observe(s)
    assert rgb.shape == (2, 16, 24, 3) and rgb.dtype == np.uint8 and depth.shape == (2, 16, 24)


def test_control_step_must_match_the_env_dt():
    cfg = dataclasses.replace(EnvConfig(), dt=0.05)
    with pytest.raises(ValueError, match="env_cfg.dt: expected the policy's control step"):
        legged.make_world(cfg, legged.random_policy(jax.random.key(0)))


def test_load_policy_names_the_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="config.json is missing"):
        legged.load_policy(tmp_path)
