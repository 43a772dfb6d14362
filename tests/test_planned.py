"""The closed loop with DiPPeST in it (dippest_jax.sim.planned), on a tiny random planner and a
small camera: the plans come from each robot's own camera, land on the floor ahead of it, and the
robots walk them."""

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax.planning import dippest
from dippest_jax.planning.dippest import DiPPeSTConfig
from dippest_jax.planning.lk import LKConfig
from dippest_jax.sim.planned import (
    PlannedConfig,
    episode_states,
    floor_path,
    goal_pixel,
    make_planned_rollout,
)
from mjx_env.camera import d435i
from mjx_env.kinematic import EnvConfig, observe, reset
from mjx_env.video import write_episode

H, W = 48, 64


def _configs(tiny, **kw):
    mcfg, _ = tiny
    env_cfg = EnvConfig(camera=d435i(width=W, height=H))
    dcfg = DiPPeSTConfig(
        model=mcfg,
        lk=LKConfig(win_size=11, max_level=2),
        n_waypoints=8,
        horizon_buckets=(32,),  # one bucket: the buckets' dispatch is test_dippest.py's
        global_horizon=32,
        steps=2,
        replans=1,
        frame_hw=(H, W),
    )
    return env_cfg, PlannedConfig(planner=dcfg, **kw)


def test_rollout_plans_from_each_camera_and_walks_the_plans(tiny, one_level, tmp_path):
    """Two environments, two frames; the first frame's global plan comes from another network
    (``PlannedConfig.global_model``, one level), exactly as ``dippest.init`` makes it alone.
    The environments run one at a time (``env_chunk=1``); the one-network rollout of all at
    once is test_parallel.py's."""
    g_cfg, g_params = one_level
    env_cfg, pcfg = _configs(tiny, n_frames=2, steps_per_frame=3, global_model=g_cfg)
    envs = jax.vmap(partial(reset, env_cfg))(jax.random.split(jax.random.key(4), 2))
    keys = jax.random.split(jax.random.key(1), 2)
    roll = make_planned_rollout(env_cfg, pcfg, env_chunk=1)
    final, log = roll(tiny[1], envs, keys, g_params)
    env0 = jax.tree.map(lambda x: x[0], envs)
    rgb, _ = observe(env_cfg, env0)
    d = dataclasses.replace(pcfg.planner, model=g_cfg)
    alone = jax.jit(partial(dippest.init, d, g_params))(
        rgb, jnp.asarray(d.current, jnp.float32), goal_pixel(env_cfg, env0), keys[0]
    )
    np.testing.assert_allclose(
        np.asarray(final.planner.global_path[0]), np.asarray(alone.global_path), atol=1e-3
    )
    t_max = pcfg.planner.t_max
    assert log.path_xy.shape == (2, 2, t_max, 2) and log.valid.shape == (2, 2)
    for leaf in jax.tree.leaves(log):
        assert np.all(np.isfinite(np.asarray(leaf, np.float64)))
    # each frame's path starts at the bottom-centre pixel: the floor just ahead of the robot
    pose = np.asarray(log.pose)
    first = np.asarray(log.path_xy)[:, :, 0]
    assert np.asarray(log.path_ok)[:, :, 0].all()
    rel = first - pose[..., :2]
    ahead = np.cos(pose[..., 2]) * rel[..., 0] + np.sin(pose[..., 2]) * rel[..., 1]
    assert np.all((ahead > 0.3) & (ahead < 2.0)), ahead
    moved = np.linalg.norm(pose[:, 1, :2] - pose[:, 0, :2], axis=-1)
    stopped = ~np.asarray(log.path_ok)[:, 0].any(-1)
    assert np.all(moved[~stopped] > 0.0)
    t = np.asarray(final.env.time)
    done = np.asarray(final.env.done)
    np.testing.assert_allclose(t[~done], 6 * env_cfg.dt, atol=1e-5)
    # one environment as an episode video, each frame drawing its own plan
    states, paths, oks = episode_states(final, log, env=1)
    assert len(states) == 3 and paths.shape == (3, t_max, 2) and oks.shape == (3, t_max)
    np.testing.assert_allclose(np.asarray(states[1].pose), pose[1, 1])
    frames = write_episode(env_cfg, states, tmp_path / "e.mp4", path_xy=paths, path_ok=oks, fps=5)
    assert frames.shape[0] == 3 and (tmp_path / "e.mp4").stat().st_size > 0


def test_goal_pixel_and_floor_path(tiny):
    env_cfg, _ = _configs(tiny)
    env = jax.jit(partial(reset, env_cfg))(jax.random.key(0))
    gpx = jax.jit(partial(goal_pixel, env_cfg))  # (jitted: op by op is slower here)
    x, y, yaw = (float(v) for v in env.pose)
    ahead = env.replace(
        scene=env.scene.replace(goal=jnp.array([x + 3 * np.cos(yaw), y + 3 * np.sin(yaw)]))
    )
    u, v = np.asarray(gpx(ahead))
    assert abs(u - env_cfg.camera.cx) < 1.0 and 0 <= v <= H - 1  # straight ahead: the centre column
    left = np.array(
        [x - 2 * np.cos(yaw) - 0.5 * np.sin(yaw), y - 2 * np.sin(yaw) + 0.5 * np.cos(yaw)]
    )
    behind = env.replace(scene=env.scene.replace(goal=jnp.asarray(left, jnp.float32)))
    np.testing.assert_allclose(np.asarray(gpx(behind)), [0.0, 0.0])  # top left
    # a pixel on the floor deprojects back onto the floor ray it came from; no hit: invalid
    depth = jnp.full((H, W), 1.5).at[0].set(jnp.inf)
    px = jnp.array([[W / 2, H - 1.0], [W / 2, 0.0]])
    xy, ok = jax.jit(partial(floor_path, env_cfg))(env, px, depth)
    assert ok.tolist() == [True, False]
    np.testing.assert_allclose(np.asarray(xy[1]), [x, y], atol=1e-6)  # invalid: the robot's spot
    assert 1.0 < float(jnp.linalg.norm(xy[0] - env.pose[:2])) < 2.5


def test_frame_size_must_match_the_camera(tiny, one_level):
    env_cfg, pcfg = _configs(tiny)
    env_cfg = EnvConfig(camera=d435i(width=100, height=100))
    with pytest.raises(ValueError, match=r"planner.frame_hw: expected the head camera's"):
        make_planned_rollout(env_cfg, pcfg)
    with pytest.raises(ValueError, match="env_chunk: expected a positive int or None, got 0"):
        make_planned_rollout(EnvConfig(camera=d435i(width=W, height=H)), pcfg, env_chunk=0)
    with pytest.raises(ValueError, match="steps_per_frame: expected an int >= 1"):
        PlannedConfig(planner=pcfg.planner, steps_per_frame=0)
    with pytest.raises(ValueError, match="global_model: expected a ModelConfig"):
        PlannedConfig(planner=pcfg.planner, global_model="dipper_bw")
    env_cfg = EnvConfig(camera=d435i(width=W, height=H))
    roll = make_planned_rollout(env_cfg, pcfg)
    with pytest.raises(ValueError, match="global_params: expected the weights"):
        roll(tiny[1], None, None, one_level[1])  # no global_model: no global_params
    two = make_planned_rollout(env_cfg, dataclasses.replace(pcfg, global_model=one_level[0]))
    with pytest.raises(ValueError, match="global_params: expected the weights"):
        two(tiny[1], None, None)
    from dippest_jax.cli import main

    bad = ["video", "--planner", "dippest", "--env", "policy_static_medium", "--policy", "/nope"]
    assert main(bad) == 2  # a policy world's missing policy is named before any work
