"""The ``kinematic`` locomotion mode: the base follows the commanded body twist exactly on the
floor plane (exact SE(2) integration over each step). For planner-only studies, CPU tests and
the largest batch sizes. Brax / Playground style: ``reset(cfg, key)`` and
``step(cfg, state, twist)`` on one environment, vmapped by :func:`make_batched`.

The trunk is a disc of ``robot_radius`` on the floor for contact with obstacles. Episode metrics
accumulate in the state: collision (any contact), goal reached (within ``goal_tol``), time to
goal, path length. Dynamic obstacles move with their scene velocity (``scene_at``). A
non-finite command marks the environment ``failed`` and leaves it where it was, without touching
the other environments of a batch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp

from mjx_env.camera import Intrinsics, camera_pose, d435i
from mjx_env.follower import FollowerConfig, follow
from mjx_env.render import render
from mjx_env.scene import BOX, Scene, SceneConfig, random_scene, scene_at
from mjx_env.world import State, initial_metrics, update_metrics


@dataclass(frozen=True)
class EnvConfig:
    scene: SceneConfig = field(default_factory=SceneConfig)
    camera: Intrinsics = field(default_factory=d435i)
    camera_mount: tuple[float, float, float] = (0.28, 0.0, 0.05)
    camera_pitch_deg: float = 10.0
    base_height: float = 0.30
    dt: float = 0.02
    robot_radius: float = 0.25
    goal_tol: float = 0.3
    max_time: float = 60.0


# the kinematic base's state is the world interface's one (physics and key unused)
EnvState = State


def integrate(pose, twist, dt):
    """Exact SE(2) integration of a constant body twist (vx, vy, wz) over dt."""
    x, y, yaw = pose
    vx, vy, wz = twist
    small = jnp.abs(wz) < 1e-6
    wz_s = jnp.where(small, 1.0, wz)
    # body-frame displacement of a constant-twist arc
    s, c = jnp.sin(wz * dt), jnp.cos(wz * dt)
    dx_b = jnp.where(small, vx * dt, (vx * s - vy * (1 - c)) / wz_s)
    dy_b = jnp.where(small, vy * dt, (vx * (1 - c) + vy * s) / wz_s)
    cy, sy = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([x + cy * dx_b - sy * dy_b, y + sy * dx_b + cy * dy_b, yaw + wz * dt])


def obstacle_clearance(scene: Scene, xy) -> jax.Array:
    """Signed floor-plane distance from xy [2] to the nearest active obstacle footprint."""
    d_rel = jnp.abs(xy - scene.pos[:, :2])
    box = jnp.linalg.norm(jnp.maximum(d_rel - scene.size[:, :2], 0.0), axis=-1) + jnp.minimum(
        jnp.max(d_rel - scene.size[:, :2], axis=-1), 0.0
    )
    round_ = jnp.linalg.norm(xy - scene.pos[:, :2], axis=-1) - scene.size[:, 0]
    d = jnp.where(scene.kind == BOX, box, round_)
    return jnp.min(jnp.where(scene.active, d, jnp.inf))


def reset(cfg: EnvConfig, key, scene: Scene | None = None) -> EnvState:
    scene = random_scene(cfg.scene, key) if scene is None else scene
    return State(scene.start, scene, jnp.zeros(()), initial_metrics(), jnp.array(False))


def step(cfg: EnvConfig, state: EnvState, twist) -> EnvState:
    twist = jnp.asarray(twist, jnp.float32)
    bad = ~jnp.all(jnp.isfinite(twist))
    frozen = state.done | bad
    new_pose = integrate(state.pose, jnp.where(bad, 0.0, twist), cfg.dt)
    pose = jnp.where(frozen, state.pose, new_pose)
    t = state.time + jnp.where(frozen, 0.0, cfg.dt)
    hit = obstacle_clearance(scene_at(state.scene, t), pose[:2]) < cfg.robot_radius
    at_goal = jnp.linalg.norm(pose[:2] - state.scene.goal) <= cfg.goal_tol
    m = update_metrics(
        state.metrics, pose=pose, prev_pose=state.pose, t=t, hit=hit, at_goal=at_goal, bad=bad
    )
    return state.replace(
        pose=pose,
        time=t,
        metrics=m,
        done=state.done | m["reached"] | bad | (t >= cfg.max_time),
    )


def head_camera_pose(cfg: EnvConfig, state: EnvState):
    """The head camera's world pose (R, t) for the base pose ``state.pose`` (x, y, yaw) at
    ``cfg.base_height``."""
    base = jnp.array([state.pose[0], state.pose[1], cfg.base_height])
    return camera_pose(base, state.pose[2], cfg.camera_mount, cfg.camera_pitch_deg)


def observe(cfg: EnvConfig, state: EnvState):
    """Head-camera (rgb [H, W, 3] uint8, depth [H, W] float32) of the current state."""
    scene = scene_at(state.scene, state.time)
    pose = head_camera_pose(cfg, state)
    return render(cfg.camera, pose, scene, goal_radius=cfg.scene.goal_radius)


def check_chunk(chunk, name: str) -> None:
    """A batch chunk size must be a positive int or None; ``name``: the argument it came from."""
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        raise ValueError(f"{name}: expected a positive int or None, got {chunk!r}")


def chunked_vmap(fn, chunk: int | None, name: str = "render_chunk"):
    """``fn`` over a batch (the leading axis of its one pytree argument), ``chunk`` elements at a
    time (``lax.map`` over chunks, vmapped inside each), to bound working memory; a batch of at
    most ``chunk`` is one ``jax.vmap``, as is any batch when ``chunk`` is None. ``name``: the
    argument named in the error for a bad ``chunk``."""
    check_chunk(chunk, name)

    def run(xs):
        n = jax.tree.leaves(xs)[0].shape[0]
        if chunk is None or n <= chunk:
            return jax.vmap(fn)(xs)
        return jax.lax.map(fn, xs, batch_size=chunk)

    return run


def make_batched(cfg: EnvConfig, render_chunk: int | None = 1024, mesh=None):
    """(reset_fn(keys [E]), step_fn(states, twists [E, 3]), observe_fn(states)): jit + vmap.

    ``observe_fn`` renders ``render_chunk`` environments at a time (``lax.map`` over chunks,
    vmapped inside each), which bounds the ray caster's working memory (about 6 MB per
    environment at 100x100 with 25 primitives: 8192 environments at once asked for 48.7 GiB on
    an H100); None renders all at once. The result is the same either way (depth up to float
    rounding). ``mesh`` (a :func:`dippest_jax.parallel.env_mesh`): the environments (a multiple
    of its devices) are split over its devices, each running the same vmapped code on its
    slice (chunked renders per device)."""
    observe_b = chunked_vmap(partial(observe, cfg), render_chunk)
    fns = (jax.vmap(partial(reset, cfg)), jax.vmap(partial(step, cfg)), observe_b)
    if mesh is None:
        return tuple(jax.jit(f) for f in fns)
    from mjx_env.sharding import shard_envs

    return tuple(shard_envs(f, mesh, (True,) * n) for f, n in zip(fns, (1, 2, 1), strict=True))


@dataclass(frozen=True)
class RolloutConfig:
    """The closed loop of :func:`make_rollout`: render the head camera, steer with pure pursuit
    along the straight line to the goal, and stop and turn in place while the depth at the
    centre of the image's lower half is below ``stop_depth`` (a reactive guard, so the camera is
    in the loop)."""

    n_steps: int = 50
    stop_depth: float = 0.6  # m
    path_points: int = 16
    follower: FollowerConfig = field(default_factory=FollowerConfig)


def closed_loop_step(cfg: EnvConfig, rc: RolloutConfig, state: EnvState) -> EnvState:
    """One closed-loop step of one environment (see :class:`RolloutConfig`)."""
    _, depth = observe(cfg, state)
    h, w = depth.shape
    centre = depth[h // 2 :, w // 3 : w - w // 3]
    blocked = jnp.min(centre) < rc.stop_depth
    line = jnp.linspace(0.0, 1.0, rc.path_points)[:, None]
    path = state.pose[:2] + line * (state.scene.goal - state.pose[:2])
    ok = jnp.ones(rc.path_points, bool)
    twist = follow(rc.follower, path, ok, state.pose[:2], state.pose[2], state.scene.goal)
    twist = jnp.where(blocked, jnp.array([0.0, 0.0, rc.follower.wz_max]), twist)
    return step(cfg, state, twist)


def make_rollout(
    cfg: EnvConfig, rc: RolloutConfig = RolloutConfig(), mesh=None, env_chunk: int | None = 4096
):
    """rollout_fn(states [E]) -> states after ``rc.n_steps`` closed-loop steps (``lax.scan``),
    jitted and vmapped (and split over ``mesh``'s devices when given).

    ``env_chunk``: at most this many environments (on each device) run at once; a larger batch
    runs its rollouts chunk after chunk (``lax.map``), with the same results. Every step renders
    the head camera of every environment it runs, about 6 MB each at 100x100, so 16,384
    environments at once asked for 95.8 GiB on an H100 (S18). None: all at once."""

    def one(state):
        body = lambda s, _: (closed_loop_step(cfg, rc, s), None)
        return jax.lax.scan(body, state, None, length=rc.n_steps)[0]

    fn = chunked_vmap(one, env_chunk, "env_chunk")
    if mesh is None:
        return jax.jit(fn)
    from mjx_env.sharding import shard_envs

    return shard_envs(fn, mesh, (True,))
