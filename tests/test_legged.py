"""The policy locomotion mode behind the twist interface (mjx_env.legged), with the shipped
policy (checkpoints/go1_policy): placement at the scene start, one control step per env dt,
metrics, failure isolation, and the robot walking the commanded twist. The batched functions are
compiled once for the module (the MJX compile dominates)."""

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest

from mjx_env import legged
from mjx_env.camera import d435i
from mjx_env.kinematic import EnvConfig
from mjx_env.scene import make_scene_config

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "go1_policy"


@pytest.fixture(scope="module")
def world():
    cfg = EnvConfig(scene=make_scene_config("static_medium"), camera=d435i(24, 16))
    return legged.make_world(cfg, legged.load_policy(SHIPPED)[0])


@pytest.fixture(scope="module")
def batched(world):
    return legged.make_batched(world)


def test_reset_places_the_go1_at_the_start_and_steps_advance_time(world, batched):
    reset, step, observe = batched
    s = reset(jax.random.split(jax.random.key(1), 2))
    types = jax.tree.map(jax.typeof, s)  # dtypes and weak types: a step keeps every one
    np.testing.assert_allclose(np.asarray(s.pose), np.asarray(s.scene.start), atol=1e-5)
    z = np.asarray(s.physics.pipeline_state.qpos)[:, 2]
    assert np.all((z > 0.2) & (z < 0.45))  # standing trunk height
    # env 0: a box around its front-right foot (contact); env 1: no obstacles
    foot = np.asarray(s.physics.pipeline_state.geom_xpos)[0, world.task.mj_model.geom("FR_foot").id]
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
    # so a jitted step compiles once, not again at its second call
    assert jax.tree.map(jax.typeof, s) == types
    np.testing.assert_allclose(np.asarray(s.time), [3 * world.env.dt, 0.0], atol=1e-6)
    assert bool(s.failed[1]) and not bool(s.failed[0])
    assert bool(s.collided[0]) and not bool(s.collided[1])
    assert np.all(np.isfinite(np.asarray(s.pose)))
    np.testing.assert_allclose(np.asarray(s.pose[1]), np.asarray(s.scene.start[1]), atol=1e-5)
    assert np.asarray(s.physics.obs)[0, 9:12].tolist() == pytest.approx([0.5, 0.0, 0.2])
    rgb, depth = observe(s)
    assert rgb.shape == (2, 16, 24, 3) and rgb.dtype == np.uint8 and depth.shape == (2, 16, 24)


def test_control_step_must_match_the_env_dt():
    cfg = dataclasses.replace(EnvConfig(), dt=0.05)
    with pytest.raises(ValueError, match="env_cfg.dt: expected the policy's control step"):
        legged.make_world(cfg, legged.random_policy(jax.random.key(0)))


def test_load_policy_names_the_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="config.json is missing"):
        legged.load_policy(tmp_path)


def test_shipped_policy_walks_the_commanded_twist(world, batched):
    """2 s at vx = 0.8 m/s (env 0) and at a yaw rate of 0.8 rad/s (env 1), from the scene
    start: env 0 covers about 1.6 m along its start heading, env 1 turns about 1.6 rad, neither
    falls (the GPU evaluation's errors are 0.017 m/s and 0.044 rad/s, checkpoint README)."""
    reset, step, _ = batched
    s = reset(jax.random.split(jax.random.key(2), 2))
    s = s.replace(scene=s.scene.replace(active=np.zeros(s.scene.active.shape, bool)))
    start = np.asarray(s.pose)
    twist = np.array([[0.8, 0.0, 0.0], [0.0, 0.0, 0.8]], np.float32)
    for _ in range(int(round(2.0 / world.env.dt))):
        s = step(s, twist)
    end = np.asarray(s.pose)
    assert not np.any(np.asarray(s.fell)) and not np.any(np.asarray(s.failed))
    heading = np.array([np.cos(start[0, 2]), np.sin(start[0, 2])])
    forward = float((end[0, :2] - start[0, :2]) @ heading)
    assert 1.2 < forward < 2.0, forward
    turned = float(np.angle(np.exp(1j * (end[1, 2] - start[1, 2]))))
    assert 1.2 < turned < 2.0, turned
    assert float(np.linalg.norm(end[1, :2] - start[1, :2])) < 0.3
