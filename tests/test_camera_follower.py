"""Deprojection round trips (eq. 8) and the pure-pursuit follower."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_env.camera import cam_to_world, camera_pose, d435i, deproject, project, world_to_cam
from mjx_env.follower import FollowerConfig, follow

DIST = (-0.05, 0.01, 0.001, -0.0005, 0.0)


def test_intrinsics_scaled_from_1280x720():
    k = d435i(160, 120)
    # fx = 920 * 160 / 1280 = 115, cy = 360 * 120 / 720 = 60
    assert (k.fx, k.fy, k.cx, k.cy) == pytest.approx((115.0, 920 * 120 / 720, 80.0, 60.0))


@pytest.mark.parametrize("dist", [(0.0,) * 5, DIST])
def test_world_pixel_world_round_trip(dist):
    k = d435i(320, 240, dist)
    pose = camera_pose(jnp.array([1.0, -2.0, 0.3]), 0.7)
    rng = np.random.default_rng(0)
    cam = np.stack([rng.uniform(-1, 1, 50), rng.uniform(-0.5, 0.5, 50), rng.uniform(1, 5, 50)], -1)
    world = cam_to_world(pose, jnp.asarray(cam, jnp.float32))
    uv, depth = project(k, world_to_cam(pose, world))
    back = cam_to_world(pose, deproject(k, uv, depth))
    np.testing.assert_allclose(np.asarray(back), np.asarray(world), atol=1e-4)


def test_projection_matches_opencv():
    k = d435i(320, 240, DIST)
    rng = np.random.default_rng(1)
    pts = np.stack([rng.uniform(-1, 1, 20), rng.uniform(-0.5, 0.5, 20), rng.uniform(1, 4, 20)], -1)
    kmat = np.array([[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1]])
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), kmat, np.array(k.dist))
    uv, _ = project(k, jnp.asarray(pts, jnp.float32))
    np.testing.assert_allclose(np.asarray(uv), ref.reshape(-1, 2), atol=1e-3)


def test_floor_point_ahead_projects_below_centre():
    k = d435i(100, 100)
    pose = camera_pose(jnp.array([0.0, 0.0, 0.3]), 0.0, mount=(0.0, 0.0, 0.0), pitch_down_deg=10)
    # straight ahead on the camera's optical axis, 2 m out: the principal point
    a = np.deg2rad(10)
    on_axis = jnp.array([2 * np.cos(a), 0.0, 0.3 - 2 * np.sin(a)])
    uv, d = project(k, world_to_cam(pose, on_axis))
    np.testing.assert_allclose(np.asarray(uv), [k.cx, k.cy], atol=1e-4)
    assert float(d) == pytest.approx(2.0, rel=1e-5)
    # floor points ahead: 1 m is atan(0.3 / 1) = 16.7 deg down (> 10: below the centre row),
    # 3 m is 5.7 deg down (< 10: above it); both on the centre column
    uv1, _ = project(k, world_to_cam(pose, jnp.array([1.0, 0.0, 0.0])))
    uv3, _ = project(k, world_to_cam(pose, jnp.array([3.0, 0.0, 0.0])))
    assert float(uv1[1]) > k.cy > float(uv3[1])
    assert float(uv1[0]) == pytest.approx(k.cx, abs=1e-4)
    # a point to the robot's left appears left of centre
    uv, _ = project(k, world_to_cam(pose, jnp.array([3.0, 0.5, 0.0])))
    assert float(uv[0]) < k.cx


CFG = FollowerConfig()


def test_straight_path_drives_forward():
    path = jnp.stack([jnp.linspace(0, 2, 20), jnp.zeros(20)], -1)
    tw = follow(CFG, path, jnp.ones(20, bool), jnp.zeros(2), 0.0, jnp.array([5.0, 0.0]))
    np.testing.assert_allclose(np.asarray(tw), [CFG.vx_max, 0.0, 0.0], atol=1e-6)


def test_left_curve_turns_left_within_limits():
    t = jnp.linspace(0, np.pi / 2, 30)
    path = jnp.stack([jnp.sin(t), 1 - jnp.cos(t)], -1)  # unit circle to the left
    tw = np.asarray(follow(CFG, path, jnp.ones(30, bool), jnp.zeros(2), 0.0, jnp.array([1.0, 1.0])))
    assert 0 < tw[0] <= CFG.vx_max and 0 < tw[2] <= CFG.wz_max and tw[1] == 0


def test_goal_correction_stop_and_no_path():
    path = jnp.stack([jnp.linspace(0, 2, 20), jnp.zeros(20)], -1)
    ok = jnp.ones(20, bool)
    # goal far to the right (bearing -pi/2): the correction turns right
    tw = follow(CFG, path, ok, jnp.zeros(2), 0.0, jnp.array([0.0, -5.0]))
    assert float(tw[2]) < 0
    # at the goal: stop
    tw = follow(CFG, path, ok, jnp.zeros(2), 0.0, jnp.array([0.1, 0.0]))
    np.testing.assert_array_equal(np.asarray(tw), 0.0)
    # no valid point (no depth anywhere), or NaN in the path: stop, never NaN
    assert not np.any(np.asarray(follow(CFG, path, ~ok, jnp.zeros(2), 0.0, jnp.ones(2) * 5)))
    bad = path.at[:, 1].set(jnp.nan)
    tw = follow(CFG, bad, ok, jnp.zeros(2), 0.0, jnp.ones(2) * 5)
    assert np.all(np.isfinite(np.asarray(tw)))


def test_goal_turn_turns_in_place_toward_a_goal_out_of_view():
    """FollowerConfig.goal_turn: beyond that bearing the robot stands and turns toward the goal
    (here to its left, while the path runs straight ahead); within it the path is walked."""
    path = jnp.stack([jnp.linspace(0, 2, 20), jnp.zeros(20)], -1)
    ok = jnp.ones(20, bool)
    cfg = FollowerConfig(goal_turn=0.75)
    tw = np.asarray(follow(cfg, path, ok, jnp.zeros(2), 0.0, jnp.array([0.0, 3.0])))
    np.testing.assert_allclose(tw, [0.0, 0.0, cfg.wz_max])
    tw = np.asarray(follow(cfg, path, ok, jnp.zeros(2), 0.0, jnp.array([3.0, 1.0])))
    np.testing.assert_allclose(
        tw, np.asarray(follow(CFG, path, ok, jnp.zeros(2), 0.0, jnp.array([3.0, 1.0])))
    )
    with pytest.raises(ValueError, match="goal_turn"):
        FollowerConfig(goal_turn=-1.0)


def test_vmapped_equals_single():
    rng = np.random.default_rng(2)
    paths = jnp.asarray(rng.uniform(-2, 2, (4, 10, 2)), jnp.float32)
    ok = jnp.asarray(rng.random((4, 10)) > 0.2)
    pos = jnp.asarray(rng.uniform(-1, 1, (4, 2)), jnp.float32)
    yaw = jnp.asarray(rng.uniform(-3, 3, 4), jnp.float32)
    goal = jnp.asarray(rng.uniform(-3, 3, (4, 2)), jnp.float32)
    batched = jax.vmap(lambda *a: follow(CFG, *a))(paths, ok, pos, yaw, goal)
    for e in range(4):
        one = follow(CFG, paths[e], ok[e], pos[e], yaw[e], goal[e])
        np.testing.assert_allclose(np.asarray(batched[e]), np.asarray(one), atol=1e-6)


def test_points_already_passed_are_not_targets():
    # robot halfway along a straight path: the start lies behind it, 1 m away (> lookahead)
    path = jnp.stack([jnp.linspace(0, 4, 41), jnp.zeros(41)], -1)
    tw = follow(CFG, path, jnp.ones(41, bool), jnp.array([1.0, 0.0]), 0.0, jnp.array([4.0, 0.0]))
    np.testing.assert_allclose(np.asarray(tw), [CFG.vx_max, 0.0, 0.0], atol=1e-6)
