"""Episode videos: a third-person chase view beside the head camera, with the path drawn.

The robot is drawn in the chase view as a box primitive (the renderer knows no meshes); the path
(world floor points) is projected into both views. Host-side drawing around jitted renders.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from mjx_env.camera import camera_pose, project, rot_z, world_to_cam
from mjx_env.kinematic import EnvConfig, EnvState, head_camera_pose, observe
from mjx_env.render import render
from mjx_env.scene import BOX, scene_at


def chase_pose(state: EnvState, back: float = 1.6, up: float = 1.1, pitch_deg: float = 30.0):
    """A camera behind and above the robot, looking along its heading."""
    base = jnp.array([state.pose[0], state.pose[1], 0.0])
    return camera_pose(base, state.pose[2], (-back, 0.0, up), pitch_deg)


def _with_robot(scene, state: EnvState, cfg: EnvConfig):
    """The scene with the robot's trunk added as a box (first slot replaced if full)."""
    body = jnp.array([state.pose[0], state.pose[1], cfg.base_height])
    yaw_r = rot_z(state.pose[2])
    half = jnp.abs(yaw_r[:2, :2]) @ jnp.array([0.19, 0.05])  # axis-aligned hull of the trunk
    cat = lambda a, b: jnp.concatenate([a, b[None]], 0)
    return scene.replace(
        kind=cat(scene.kind, jnp.int32(BOX)),
        pos=cat(scene.pos, body),
        size=cat(scene.size, jnp.array([half[0], half[1], 0.06])),
        colour=cat(scene.colour, jnp.array([0.9, 0.6, 0.1])),
        active=cat(scene.active, jnp.array(True)),
        vel=cat(scene.vel, jnp.zeros(2)),
    )


def episode_frame(cfg: EnvConfig, state: EnvState, chase_intr):
    """-> (head rgb, chase rgb) uint8 for one state (jit this)."""
    head, _ = observe(cfg, state)
    scene = _with_robot(scene_at(state.scene, state.time), state, cfg)
    chase, _ = render(chase_intr, chase_pose(state), scene, max_depth=30.0)
    return head, chase


def _draw_path(img, intr, pose, path_xy, colour, scale):
    pts = jnp.concatenate([jnp.asarray(path_xy), jnp.zeros((len(path_xy), 1))], -1)
    uv, z = project(intr, world_to_cam(pose, pts))
    uv, z = np.asarray(uv), np.asarray(z)
    ok = z > 0.05
    if ok.sum() > 1:
        p = np.round((uv[ok] + 0.5) * scale).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [p], False, colour, 2, cv2.LINE_AA)


def write_episode(
    cfg: EnvConfig,
    states: list[EnvState],
    out_path,
    path_xy=None,
    fps=25,
    chase_intr=None,
    scale: int = 3,
    path_ok=None,
):
    """Render ``states`` (one per frame) side by side and write an MP4 (or GIF by extension).
    path_xy: one floor path [T, 2] drawn on every frame, or one per frame [len(states), T, 2]
    (a planner's); path_ok: which of its points to draw ([T] or [len(states), T]; default
    all)."""
    from mjx_env.camera import d435i

    chase_intr = chase_intr or d435i(cfg.camera.width, cfg.camera.height)
    frame_fn = jax.jit(lambda s: episode_frame(cfg, s, chase_intr))
    per_frame = path_xy is not None and np.ndim(path_xy) == 3
    if per_frame and len(path_xy) != len(states):
        raise ValueError(
            f"path_xy: expected one path per state ({len(states)}), got {len(path_xy)}"
        )
    frames = []
    for i, st in enumerate(states):
        head, chase = (np.ascontiguousarray(np.asarray(a)) for a in frame_fn(st))
        head = cv2.resize(head, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        chase = cv2.resize(chase, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        if path_xy is not None:
            p = np.asarray(path_xy[i] if per_frame else path_xy)
            if path_ok is not None:
                p = p[np.asarray(path_ok[i] if np.ndim(path_ok) == 2 else path_ok, bool)]
            hp = head_camera_pose(cfg, st)
            _draw_path(head, cfg.camera, hp, p, (40, 200, 60), scale)
            _draw_path(chase, chase_intr, chase_pose(st), p, (40, 200, 60), scale)
        frames.append(np.concatenate([chase, head], axis=1))
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    if not writer.isOpened():
        raise OSError(f"out: could not open a video writer for {out}")
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    return np.stack(frames)


def straight_line_episode(
    cfg: EnvConfig, key, seconds: float = 8.0, fps: int = 10, n_path=40, policy=None
):
    """An episode in which the pure-pursuit follower tracks the straight start-goal line (no
    planner): a visual check of the world, the camera and the follower. ``policy`` None: the
    kinematic mode; a policy (:func:`mjx_env.legged.load_policy`): the ``policy`` mode, the
    follower's twist walked by the trained Go1 in MJX (the chase view draws its trunk pose).
    -> (states, one per frame; path_xy [n_path, 2])."""
    from mjx_env.follower import FollowerConfig, follow

    if seconds <= 0 or fps <= 0:
        raise ValueError(f"seconds, fps: expected > 0, got {seconds}, {fps}")
    if policy is None:
        from mjx_env.kinematic import reset as reset_w
        from mjx_env.kinematic import step as step_w

        reset = lambda k: reset_w(cfg, k)
        step = lambda s, tw: step_w(cfg, s, tw)
    else:
        from mjx_env import legged

        world = legged.make_world(cfg, policy)
        reset = lambda k: legged.reset(world, k)
        step = lambda s, tw: legged.step(world, s, tw)
    fcfg = FollowerConfig()
    state = jax.jit(reset)(key)
    path = jnp.linspace(state.scene.start[:2], state.scene.goal, n_path)
    ok = jnp.ones(n_path, bool)
    sub = max(1, int(round(1.0 / (fps * cfg.dt))))

    @jax.jit
    def advance(st):
        def one(s, _):
            tw = follow(fcfg, path, ok, s.pose[:2], s.pose[2], s.scene.goal)
            return step(s, tw), None

        return jax.lax.scan(one, st, None, length=sub)[0]

    states = [state]
    for _ in range(int(seconds * fps)):
        states.append(advance(states[-1]))
    return states, path
