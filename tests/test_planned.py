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


def test_the_depth_margin_widens_obstacles_on_the_floor(tiny):
    """sim.margin.inflate (PlannedConfig.margin): with the depth image, the floor pixels whose
    points lie within the margin of an obstacle's footprint take the obstacles' colour, and
    no others; margin 0 leaves the image as it is; the closed loop's planner_view applies it."""
    from dippest_jax.sim.margin import inflate, obstacle_pixels
    from dippest_jax.sim.planned import planner_view
    from mjx_env.kinematic import head_camera_pose, obstacle_clearance
    from mjx_env.registry import make_env

    env = make_env("kinematic_static_medium")
    env = dataclasses.replace(env, scene=dataclasses.replace(env.scene, blockers=1,
                                                             blocker_height=0.1))  # fmt: skip
    st = reset(env, jax.random.key(0))
    rgb, depth = observe(env, st)
    pose = head_camera_pose(env, st)
    same, obst = inflate(env.camera, pose, rgb, depth, 0.0)
    np.testing.assert_array_equal(np.asarray(same), np.asarray(rgb))
    out, grown = inflate(env.camera, pose, rgb, depth, 0.3)
    _, floor, pts = obstacle_pixels(env.camera, pose, depth)
    clear = np.asarray(
        jax.vmap(lambda p: obstacle_clearance(st.scene, p))(pts[..., :2].reshape(-1, 2))
    )
    clear = clear.reshape(depth.shape)
    painted = np.asarray(grown & ~obst)
    changed = np.any(np.asarray(out) != np.asarray(rgb), -1)
    assert painted.sum() > 50 and not changed[~painted].any()
    assert clear[painted].max() < 0.3 + 0.1  # within the margin (and the grid's cells)
    # round the blocker (a box in full view; obstacles out of the image or hidden behind
    # others cannot be widened), every floor pixel well inside the margin
    box = st.scene.replace(active=st.scene.active & (jnp.arange(st.scene.active.shape[0]) == 0))
    to_box = jax.vmap(lambda p: obstacle_clearance(box, p))(pts[..., :2].reshape(-1, 2))
    near = np.asarray(floor) & (np.asarray(to_box).reshape(depth.shape) < 0.3 - 0.1)
    assert near.sum() > 20 and painted[near].all()
    with pytest.raises(ValueError, match="margin"):
        inflate(env.camera, pose, rgb, depth, -1.0)
    dcfg = DiPPeSTConfig(model=tiny[0], frame_hw=(env.camera.height, env.camera.width))
    pcfg = PlannedConfig(dcfg, margin=0.3)
    np.testing.assert_array_equal(np.asarray(planner_view(env, pcfg, st)[0]), np.asarray(out))
    with pytest.raises(ValueError, match="margin"):
        PlannedConfig(dcfg, margin=-0.1)


def test_with_the_stop_fallback_a_robot_stands_on_a_frame_with_no_valid_plan(tiny):
    """DiPPeSTConfig.fallback "stop" in the closed loop: a frame whose candidates all fail the
    validity check walks nothing (the follower's safe stop), where "keep" walks the previous
    plan; the tiny untrained network's candidates fail on most frames."""
    env_cfg, pcfg = _configs(tiny, n_frames=3, steps_per_frame=2)
    envs = jax.vmap(partial(reset, env_cfg))(jax.random.split(jax.random.key(4), 2))
    keys = jax.random.split(jax.random.key(1), 2)
    stop = dataclasses.replace(pcfg, planner=dataclasses.replace(pcfg.planner, fallback="stop"))
    final, log = make_planned_rollout(env_cfg, stop, env_chunk=None)(tiny[1], envs, keys)
    poses = np.concatenate([np.asarray(log.pose), np.asarray(final.env.pose)[:, None]], 1)
    invalid = ~np.asarray(log.valid)
    assert invalid.any()
    np.testing.assert_array_equal(poses[:, 1:][invalid], poses[:, :-1][invalid])
    assert not np.asarray(log.path_ok)[invalid].any()
    with pytest.raises(ValueError, match="check_region"):
        dataclasses.replace(pcfg.planner, check_region="image")


def test_the_floor_fallback_walks_the_last_valid_plan_where_it_was_put(tiny):
    """PlannedConfig.hold_floor (eval-sim's --fallback floor): a frame with no valid candidate
    walks the floor points of the last valid plan (at first the global plan's, deprojected at
    the start), unchanged, and a valid frame walks its own plan and holds it. With
    ``tracker="odometry"`` every frame's goal is the goal's true pixel at that pose. The frame-0
    plan takes ``global_guidance`` where the local frames keep theirs."""
    from dippest_jax.diffusion.guidance import GuidanceConfig
    from dippest_jax.sim.planned import batch_configs, global_planner, start

    env_cfg, pcfg = _configs(
        tiny, n_frames=4, steps_per_frame=2, hold_floor=True, tracker="odometry"
    )
    envs = jax.vmap(partial(reset, env_cfg))(jax.random.split(jax.random.key(4), 2))
    keys = jax.random.split(jax.random.key(1), 2)
    final, log = make_planned_rollout(env_cfg, pcfg, env_chunk=None)(tiny[1], envs, keys)
    c0 = batch_configs(pcfg, 2)[0]  # the rollout's frame-0 config
    s0 = jax.jit(jax.vmap(partial(start, env_cfg, c0, tiny[1])))(envs, keys)
    valid, xy = np.asarray(log.valid), np.asarray(log.path_xy)
    ok = np.asarray(log.path_ok)
    assert (~valid).any()
    for e in range(2):
        held, held_ok = np.asarray(s0.held_xy[e]), np.asarray(s0.held_ok[e])
        for f in range(valid.shape[1]):
            if not valid[e, f]:
                # (the global plan computed apart: equal up to the compiled programs' rounding)
                np.testing.assert_allclose(xy[e, f], held, atol=1e-5)
                np.testing.assert_array_equal(ok[e, f], held_ok)
            held, held_ok = xy[e, f], ok[e, f]
            env_f = jax.tree.map(lambda a, e=e: a[e], envs).replace(pose=log.pose[e, f])
            np.testing.assert_allclose(log.goal_px[e, f], goal_pixel(env_cfg, env_f), atol=1e-4)
    assert np.isfinite(xy).all()
    s_e = jax.tree.map(lambda a: a[0], final.planner)
    rgb, _ = observe(env_cfg, jax.tree.map(lambda a: a[0], envs))
    with pytest.raises(ValueError, match="tracked points"):
        dippest.step(pcfg.planner, tiny[1], s_e, rgb, (jnp.zeros((3, 2)), jnp.ones(3, bool)))
    with pytest.raises(ValueError, match="hold_floor"):
        stop = dataclasses.replace(pcfg.planner, fallback="stop")
        PlannedConfig(stop, hold_floor=True)
    g = GuidanceConfig(scale=2.0)
    both = PlannedConfig(pcfg.planner, global_guidance=g)
    assert global_planner(both).guidance == g and both.planner.guidance == GuidanceConfig()
    c_init, c_step = batch_configs(both, 2)
    assert c_init.planner.guidance == g and c_step.planner.guidance == GuidanceConfig()
    with pytest.raises(ValueError, match="global_guidance"):
        PlannedConfig(pcfg.planner, global_guidance=2.0)


def test_odometry_tracks_put_floor_points_back_on_their_pixels(tiny):
    """PlannedConfig.tracker "odometry": a floor point deprojected from a pixel projects back
    onto that pixel (within the nearest-pixel rounding), the goal onto ``goal_pixel``, a point
    behind the robot is not tracked (the rollout with these tracks is the floor test's)."""
    from dippest_jax.sim.planned import odometry_tracks

    env_cfg, pcfg = _configs(tiny, tracker="odometry")
    env = reset(env_cfg, jax.random.key(4))
    _, depth = observe(env_cfg, env)
    px = jnp.array([[32.0, 46.0], [20.0, 45.0], [44.0, 44.0]])  # the floor just ahead
    xy, ok = floor_path(env_cfg, env, px, depth)
    assert bool(ok.all())
    yaw = env.pose[2]
    behind = env.pose[:2] - 2.0 * jnp.stack([jnp.cos(yaw), jnp.sin(yaw)])
    q, ok_q = odometry_tracks(env_cfg, env, jnp.concatenate([xy, behind[None]]), jnp.ones(4, bool))
    np.testing.assert_allclose(q[:3], px, atol=0.75)
    np.testing.assert_array_equal(np.asarray(ok_q), [True, True, True, False, True])
    np.testing.assert_allclose(q[4], goal_pixel(env_cfg, env), atol=1e-5)
    with pytest.raises(ValueError, match="tracker"):
        PlannedConfig(pcfg.planner, tracker="flow")
