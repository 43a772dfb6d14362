"""Kinematic world: exact twist following, contact metrics, camera rendering of a known scene."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_env.camera import camera_pose, d435i, project, world_to_cam
from mjx_env.kinematic import (
    EnvConfig,
    RolloutConfig,
    integrate,
    make_batched,
    make_rollout,
    observe,
    reset,
    step,
)
from mjx_env.scene import BOX, SPHERE, Scene, make_scene_config

CFG = EnvConfig(camera=d435i(64, 48))


def one_box_scene(x=2.0, y=0.0, half=(0.3, 0.3, 0.4), kind=BOX):
    """One active obstacle (a box, or a sphere of radius half[0]) and one inactive slot."""
    return Scene(
        kind=jnp.array([kind, SPHERE]),
        pos=jnp.array([[x, y, half[2] if kind == BOX else half[0]], [0.0, 0.0, 0.0]]),
        size=jnp.array([list(half), [0.1, 0, 0]]),
        colour=jnp.array([[0.1, 0.8, 0.1], [0, 0, 0]]),
        active=jnp.array([True, False]),
        floor_colour=jnp.array([0.7, 0.7, 0.7]),
        pads=jnp.zeros((1, 4)) - 100,
        pad_colour=jnp.zeros((1, 3)),
        goal=jnp.array([5.0, 0.0]),
        start=jnp.zeros(3),
        vel=jnp.zeros((2, 2)),
    )


def test_kinematic_follows_twist_exactly():
    st = reset(CFG, jax.random.key(0), one_box_scene(x=50.0))
    vx, wz = 0.5, 0.4
    for _ in range(100):
        st = step(CFG, st, jnp.array([vx, 0.0, wz]))
    # a circle of radius vx / wz = 1.25 m: after t = 2 s the heading is 0.8 rad
    t = 100 * CFG.dt
    want = [vx / wz * np.sin(wz * t), vx / wz * (1 - np.cos(wz * t)), wz * t]
    np.testing.assert_allclose(np.asarray(st.pose), want, atol=1e-5)
    assert float(st.path_length) == pytest.approx(vx * t, rel=1e-4)
    # integration composes: one 2 s step equals 100 small ones
    np.testing.assert_allclose(
        np.asarray(integrate(jnp.zeros(3), jnp.array([vx, 0.0, wz]), t)), want, atol=1e-5
    )


def test_collision_goal_and_nan_handling():
    st = reset(CFG, jax.random.key(0), one_box_scene(x=1.0))
    for _ in range(40):  # drive straight into the box: its face is at x = 0.7
        st = step(CFG, st, jnp.array([1.0, 0.0, 0.0]))
    assert bool(st.collided)
    st = reset(CFG, jax.random.key(0), one_box_scene(x=50.0))
    for _ in range(300):
        st = step(CFG, st, jnp.array([1.0, 0.0, 0.0]))
    assert bool(st.reached) and not bool(st.collided)
    # goal at x = 5 with tolerance 0.3: first reached at x >= 4.7, i.e. t = 4.70 s (235 steps)
    assert float(st.time_to_goal) == pytest.approx(4.7, abs=CFG.dt + 1e-6)
    st = reset(CFG, jax.random.key(0), one_box_scene(x=50.0))
    st = step(CFG, st, jnp.array([jnp.nan, 0.0, 0.0]))
    assert bool(st.failed) and bool(st.done)
    np.testing.assert_array_equal(np.asarray(st.pose), 0.0)


def test_camera_sees_box_at_projected_pixel_with_right_depth():
    cfg = EnvConfig(camera=d435i(96, 72), camera_mount=(0.0, 0.0, 0.0))
    scene = one_box_scene(x=2.0, half=(0.3, 0.3, 0.4))
    st = reset(cfg, jax.random.key(0), scene)
    rgb, depth = observe(cfg, st)
    pose = camera_pose(jnp.array([0.0, 0.0, cfg.base_height]), 0.0, (0.0, 0.0, 0.0), 10.0)
    # the centre of the box's front face (x = 1.7, z = 0.3 = camera height)
    face = jnp.array([1.7, 0.0, 0.3])
    uv, z = project(cfg.camera, world_to_cam(pose, face))
    u, v = (int(round(float(a))) for a in uv)
    # the front face (normal -x) faces away from the light: ambient only, colour * 0.35 * 255
    # = (0.1, 0.8, 0.1) * 89.25 -> (9, 71, 9)
    np.testing.assert_array_equal(np.asarray(rgb[v, u]), [9, 71, 9])
    # depth at that pixel: the hit lies on the face plane x = 1.7 -> camera z equals z there
    assert float(depth[v, u]) == pytest.approx(float(z), rel=2e-2)
    # a pixel near the bottom of the image sees the grey floor; the top row sees the sky (depth 0)
    assert abs(int(rgb[-1, 2, 0]) - int(rgb[-1, 2, 1])) < 5 and float(depth[-1, 2]) > 0
    assert float(depth[0, 0]) == 0.0
    # floor depth matches geometry: the bottom-centre ray hits z = 0
    r, t = pose
    v_b = cfg.camera.height - 1
    d_cam = jnp.array(
        [
            (cfg.camera.cx - cfg.camera.cx) / cfg.camera.fx,
            (v_b - cfg.camera.cy) / cfg.camera.fy,
            1.0,
        ]
    )
    d_w = r @ d_cam
    want = -t[2] / d_w[2]
    assert float(depth[v_b, int(cfg.camera.cx)]) == pytest.approx(float(want), rel=2e-2)


def test_batched_equals_single_and_presets():
    cfg = EnvConfig(scene=make_scene_config("static_medium"), camera=d435i(32, 24))
    reset_b, step_b, obs_b = make_batched(cfg)
    keys = jax.random.split(jax.random.key(3), 3)
    sb = reset_b(keys)
    types = jax.tree.map(jax.typeof, sb)
    tw = jnp.array([[0.5, 0.0, 0.1], [0.3, 0.1, -0.2], [0.8, 0.0, 0.0]])
    sb = step_b(sb, tw)
    # a step keeps every dtype and weak type of the state: a jitted step compiles once
    assert jax.tree.map(jax.typeof, sb) == types
    rgb_b, depth_b = obs_b(sb)
    for e in range(3):
        s = step(cfg, reset(cfg, keys[e]), tw[e])
        np.testing.assert_allclose(np.asarray(sb.pose[e]), np.asarray(s.pose), atol=1e-6)
        rgb, depth = observe(cfg, s)
        np.testing.assert_array_equal(np.asarray(rgb_b[e]), np.asarray(rgb))
    # rendering in chunks of 2 (a full chunk and a remainder) gives the same frames
    rgb_c, depth_c = make_batched(cfg, render_chunk=2)[2](sb)
    np.testing.assert_array_equal(np.asarray(rgb_c), np.asarray(rgb_b))
    np.testing.assert_allclose(np.asarray(depth_c), np.asarray(depth_b), rtol=1e-5)
    with pytest.raises(ValueError, match="render_chunk"):
        make_batched(cfg, render_chunk=0)
    # a rollout chunk after chunk (2 + 1 environments) equals all at once
    rc = RolloutConfig(n_steps=3)
    np.testing.assert_allclose(
        np.asarray(make_rollout(cfg, rc, env_chunk=2)(sb).pose),
        np.asarray(make_rollout(cfg, rc, env_chunk=None)(sb).pose),
        atol=1e-6,
    )
    with pytest.raises(ValueError, match="env_chunk: expected a positive int or None, got 0"):
        make_rollout(cfg, rc, env_chunk=0)
    with pytest.raises(ValueError, match="unknown scene preset"):
        make_scene_config("dense_jungle")


def test_scene_keeps_start_and_goal_clear():
    from mjx_env.kinematic import obstacle_clearance
    from mjx_env.scene import random_scene

    cfg = make_scene_config("static_high")
    for i in range(5):
        sc = random_scene(cfg, jax.random.key(i))
        assert float(obstacle_clearance(sc, sc.start[:2])) > 0.5
        assert float(obstacle_clearance(sc, sc.goal)) > 0.4


def test_blockers_cut_the_start_goal_line_and_leave_the_rest_of_the_scene():
    """``SceneConfig.blockers``: obstacles on the start-goal segment (the presets keep a passage
    along it), static, in the first slots; every other obstacle is the one of the scene drawn
    without blockers from the same key."""
    import dataclasses

    from mjx_env.kinematic import obstacle_clearance
    from mjx_env.scene import random_scene

    def line_clearance(s):
        line = jnp.linspace(s.start[:2], s.goal, 60)
        return float(jnp.min(jax.vmap(lambda p: obstacle_clearance(s, p))(line)))

    base = make_scene_config("dynamic_medium")
    with_b = dataclasses.replace(base, blockers=2)
    for i in range(4):
        k = jax.random.key(i)
        s0, s2 = random_scene(base, k), random_scene(with_b, k)
        assert line_clearance(s0) > 0.2 > 0.0 > line_clearance(s2)
        assert bool(s2.active[:2].all()) and float(jnp.abs(s2.vel[:2]).max()) == 0.0
        for name in ("pos", "size", "active", "vel", "kind"):
            np.testing.assert_array_equal(getattr(s0, name)[2:], getattr(s2, name)[2:])
        np.testing.assert_array_equal(s0.goal, s2.goal)


def test_low_blockers_are_boxes_that_keep_the_goal_in_the_head_cameras_view():
    """``SceneConfig.blocker_height``: the blockers become boxes that tall, still on the
    start-goal line; from the start, the head camera's depth at the goal's pixel is what it is
    without the blocker past a 0.1 m box (the goal stays in view), and nearer (the blocker)
    with the default tall blockers."""
    import dataclasses

    from mjx_env.kinematic import head_camera_pose, observe, obstacle_clearance
    from mjx_env.registry import make_env
    from mjx_env.scene import random_scene

    env = make_env("kinematic_static_medium")
    tall = dataclasses.replace(env.scene, blockers=1)
    low = dataclasses.replace(tall, blocker_height=0.1)
    hidden = {"tall": 0, "low": 0}
    for i in range(4):
        k = jax.random.key(i)

        def goal_depth(sc_cfg, k=k):
            sc = random_scene(sc_cfg, k)
            st = reset(dataclasses.replace(env, scene=sc_cfg), k, sc)
            _, depth = observe(env, st)
            g = jnp.array([sc.goal[0], sc.goal[1], 0.0])
            uv, _ = project(env.camera, world_to_cam(head_camera_pose(env, st), g))
            return sc, float(depth[int(round(float(uv[1]))), int(round(float(uv[0])))])

        _, free = goal_depth(env.scene)
        for name, sc_cfg in (("tall", tall), ("low", low)):
            sc, d = goal_depth(sc_cfg)
            line = jnp.linspace(sc.start[:2], sc.goal, 60)
            assert float(jnp.min(jax.vmap(lambda p, s=sc: obstacle_clearance(s, p))(line))) < 0
            hidden[name] += d < free - 0.5
        assert int(sc.kind[0]) == BOX
        np.testing.assert_allclose(np.asarray(sc.size[0, 2]), 0.05, atol=1e-6)
        np.testing.assert_allclose(np.asarray(sc.pos[0, 2]), 0.05, atol=1e-6)
    assert hidden == {"tall": 4, "low": 0}, hidden


def test_dynamic_obstacle_moves_and_hits_a_standing_robot():
    # a sphere of radius 0.2 at (0, 1.5) walking at -0.5 m/s in y towards a robot at the origin:
    # contact when 1.5 - 0.5 t - 0.2 < robot_radius 0.25, i.e. t > 2.1 s
    sc = one_box_scene(x=0.0, y=1.5, half=(0.2, 0.0, 0.0), kind=SPHERE)
    sc = sc.replace(vel=jnp.array([[0.0, -0.5], [0.0, 0.0]]))
    st = reset(CFG, jax.random.key(0), sc)
    hit_at = None
    for i in range(150):
        st = step(CFG, st, jnp.zeros(3))
        if hit_at is None and bool(st.collided):
            hit_at = (i + 1) * CFG.dt
    assert hit_at == pytest.approx(2.1, abs=CFG.dt + 1e-6)
    from mjx_env.scene import make_scene_config, random_scene

    dyn = random_scene(make_scene_config("dynamic_high"), jax.random.key(1))
    moving = np.asarray(jnp.linalg.norm(dyn.vel, axis=-1) > 0)
    assert moving.any() and not moving.all()
    assert np.all(np.asarray(dyn.vel[:, 0]) == 0)  # crossing the start-goal line (along y)


def test_episode_video_side_by_side(tmp_path):
    import cv2

    from mjx_env.video import write_episode

    cfg = EnvConfig(camera=d435i(32, 24))
    st = reset(cfg, jax.random.key(0), one_box_scene(x=2.0))
    states = [st]
    for _ in range(2):
        states.append(step(cfg, states[-1], jnp.array([1.0, 0.0, 0.0])))
    path = jnp.linspace(jnp.zeros(2), jnp.array([5.0, 0.0]), 10)
    frames = write_episode(cfg, states, tmp_path / "ep.mp4", path_xy=path, scale=2)
    assert frames.shape == (3, 48, 128, 3)  # chase | head, each 32x24 at scale 2
    # the path (green) is drawn in the head view's lower half
    head = frames[0, :, 64:]
    green = (head[..., 1] > 150) & (head[..., 0] < 100)
    assert green[24:].any()
    cap = cv2.VideoCapture(str(tmp_path / "ep.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 3


def test_camera_views_and_named_environments():
    from mjx_env.camera import camera_pose, project, world_to_cam
    from mjx_env.registry import CAMERA_VIEWS, ENV_NAMES, make_env

    assert "kinematic_dynamic_high" in ENV_NAMES and "policy_static_low" in ENV_NAMES
    cfg = make_env("kinematic_static_low", view="top_down", resolution=(64, 48))
    assert cfg.camera.width == 64 and cfg.camera_pitch_deg == 90.0
    # top-down: the floor point under the camera is the image centre, at depth = camera height
    mount, _ = CAMERA_VIEWS["top_down"]
    base = jnp.array([1.0, 2.0, cfg.base_height])
    pose = camera_pose(base, 0.0, cfg.camera_mount, cfg.camera_pitch_deg)
    below = jnp.array([[1.0 + mount[0], 2.0, 0.0]])
    uv, z = project(cfg.camera, world_to_cam(pose, below))
    np.testing.assert_allclose(np.asarray(uv[0]), [cfg.camera.cx, cfg.camera.cy], atol=1e-4)
    assert float(z[0]) == pytest.approx(cfg.base_height + mount[2], abs=1e-5)
    # a point ahead of the robot appears higher up in the image (smaller row)
    ahead = jnp.array([[1.0 + mount[0] + 0.5, 2.0, 0.0]])
    assert float(project(cfg.camera, world_to_cam(pose, ahead))[0][0, 1]) < cfg.camera.cy
    # human eye is higher than robot eye
    hu = make_env("kinematic_static_low", view="human_eye")
    assert hu.camera_mount[2] > make_env("kinematic_static_low").camera_mount[2]
    with pytest.raises(ValueError, match="name: unknown environment"):
        make_env("kinematic_lava")
    with pytest.raises(ValueError, match="view: expected one of"):
        make_env("kinematic_static_low", view="fisheye")


def test_cli_video_writes_an_episode(tmp_path):
    import cv2

    from dippest_jax.cli import main

    out = tmp_path / "ep.mp4"
    sheet = tmp_path / "sheet.png"
    args = ["video", "--res", "32x24", "--seconds", "0.4", "--fps", "5", "--out", str(out)]
    assert main([*args, "--sheet", str(sheet)]) == 0
    # the sheet: the episode's 3 frames (fewer than 4) one above the other
    assert cv2.imread(str(sheet)).shape == (3 * 3 * 24, 2 * 3 * 32, 3)
    cap = cv2.VideoCapture(str(out))
    n = 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        n += 1
        assert f.shape[1] == 2 * 3 * 32  # chase view and head camera side by side, scaled 3x
    assert n == 3
    assert main(["video", "--env", "kinematic_lava", "--out", str(out)]) == 2
