"""The dynamic window approach on the head camera's depth image: a classical local planner for
the evaluation's baseline row (Fox, Burgard and Thrun, "The dynamic window approach to collision
avoidance", IEEE RAM 1997).

Each frame, the depth image (every ``stride``-th row and column) is deprojected into world
points (eq. (8) of arXiv 2405.19232, as DiPPeST's local path is), and the points between
``min_height`` and ``max_height`` above the floor within ``max_range`` are the obstacles. Arcs of
constant forward speed ``v`` and turn rate ``w`` (a grid over the window ``[v_max / n_v, v_max]``
x ``[-w_max, w_max]``) are rolled out for ``horizon`` seconds from the robot's pose, and each is
scored by

    cost = w_goal * |end - goal| + w_clear * max(0, clear_cap - clearance)
           + w_speed * (v_max - v) + blocked * (1 + margin - clearance) * 100

where clearance is the smallest distance of the arc's points to an obstacle point less the
robot's radius and ``blocked`` says it is below ``margin``. The cheapest arc is the frame's
path, followed by the evaluation's follower like every other method's. It has no map: the
obstacle points of the last ``memory`` frames (world coordinates) are all it knows, so an
obstacle it is passing, already out of the camera's view, still counts for a moment.

Pure functions of one environment; the evaluation vmaps them.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from mjx_env.camera import Intrinsics, cam_to_world, deproject

FAR = 1e3  # m: where an unused obstacle point is put


@dataclass(frozen=True)
class DWAConfig:
    v_max: float = 0.8  # m/s: the fastest arc (the follower's vx_max)
    w_max: float = 1.0  # rad/s: the sharpest turn either way (the follower's wz_max)
    n_v: int = 4  # forward speeds in the window
    n_w: int = 11  # turn rates in the window
    horizon: float = 2.0  # s an arc is rolled out for
    check_points: int = 16  # points of each arc checked for clearance
    stride: int = 4  # depth pixels used: every stride-th row and column
    min_height: float = 0.05  # m: points lower than this are the floor
    max_height: float = 1.0  # m: points higher than this pass over the robot
    max_range: float = 4.0  # m: farther depth is ignored
    margin: float = 0.05  # m of clearance below which an arc is blocked
    clear_cap: float = 0.5  # m: clearance beyond this earns nothing more
    w_goal: float = 1.0
    w_clear: float = 1.0
    w_speed: float = 0.3
    memory: int = 5  # frames whose obstacle points are kept (1 s at 5 Hz)

    def __post_init__(self):
        for name in ("n_v", "n_w", "check_points", "stride", "memory"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"dwa.{name}: expected an int >= 1, got {v!r}")
        for name in ("v_max", "w_max", "horizon", "max_range"):
            if not getattr(self, name) > 0:
                raise ValueError(f"dwa.{name}: expected > 0, got {getattr(self, name)!r}")
        if not self.max_height > self.min_height:
            raise ValueError(
                f"dwa.min_height, max_height: expected min < max, got {self.min_height!r}, "
                f"{self.max_height!r}"
            )


def n_points(cfg: DWAConfig, intr: Intrinsics) -> int:
    """Obstacle points a frame gives: ceil(H / stride) * ceil(W / stride)."""
    return -(-intr.height // cfg.stride) * -(-intr.width // cfg.stride)


def empty_memory(cfg: DWAConfig, intr: Intrinsics):
    """The obstacle memory before the first frame: [memory, N, 2], every point far away."""
    return jnp.full((cfg.memory, n_points(cfg, intr), 2), FAR, jnp.float32)


def obstacle_points(cfg: DWAConfig, intr: Intrinsics, cam_pose, depth):
    """depth [H, W] (m along the optical axis; inf or <= 0 where nothing) -> (points [N, 2]
    world floor coordinates, used [N] bool), N = ceil(H / stride) * ceil(W / stride)."""
    h, w = depth.shape
    rows = jnp.arange(0, h, cfg.stride)
    cols = jnp.arange(0, w, cfg.stride)
    d = depth[rows][:, cols].reshape(-1)
    v, u = jnp.meshgrid(rows, cols, indexing="ij")
    uv = jnp.stack([u.reshape(-1), v.reshape(-1)], -1).astype(jnp.float32)
    ok = jnp.isfinite(d) & (d > 0) & (d < cfg.max_range)
    p = cam_to_world(cam_pose, deproject(intr, uv, jnp.where(ok, d, 1.0)))
    used = ok & (p[:, 2] > cfg.min_height) & (p[:, 2] < cfg.max_height)
    return jnp.where(used[:, None], p[:, :2], FAR), used


def arcs(cfg: DWAConfig, pos_xy, yaw, n_points: int):
    """The window's arcs from the pose: (points [A, n_points, 2], v [A]), A = n_v * n_w; point 0
    is the robot's position, the last is ``horizon`` seconds on."""
    vs = cfg.v_max * jnp.arange(1, cfg.n_v + 1) / cfg.n_v
    ws = jnp.linspace(-cfg.w_max, cfg.w_max, cfg.n_w)
    v, w = (a.reshape(-1) for a in jnp.meshgrid(vs, ws, indexing="ij"))
    dt = cfg.horizon / max(n_points - 1, 1)
    k = jnp.arange(n_points - 1, dtype=jnp.float32)
    heading = yaw + w[:, None] * (k + 0.5) * dt  # midpoint rule for each step's direction
    step = v[:, None, None] * dt * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
    pts = jnp.concatenate([jnp.zeros_like(step[:, :1]), jnp.cumsum(step, axis=1)], axis=1)
    return pos_xy + pts, v


def choose(cfg: DWAConfig, paths, v, obstacles, goal_xy, radius: float):
    """The index of the cheapest arc of ``paths`` [A, T, 2] with speeds ``v`` [A] against
    obstacle points [N, 2]."""
    t = paths.shape[1]
    idx = jnp.round(jnp.linspace(0, t - 1, min(cfg.check_points, t))).astype(jnp.int32)
    probe = paths[:, idx]  # [A, P, 2]
    dist = jnp.linalg.norm(probe[:, :, None, :] - obstacles[None, None], axis=-1)
    clearance = dist.min(axis=(1, 2)) - radius
    blocked = clearance < cfg.margin
    cost = (
        cfg.w_goal * jnp.linalg.norm(paths[:, -1] - goal_xy, axis=-1)
        + cfg.w_clear * jnp.maximum(0.0, cfg.clear_cap - clearance)
        + cfg.w_speed * (cfg.v_max - v)
        + jnp.where(blocked, (1.0 + cfg.margin - clearance) * 100.0, 0.0)
    )
    return jnp.argmin(cost)


def dwa_path(cfg: DWAConfig, intr: Intrinsics, cam_pose, depth, pos_xy, yaw, goal_xy, radius,
             n_points: int, memory):  # fmt: skip
    """One frame of the dynamic window approach -> (the chosen arc as a world path [n_points,
    2], the memory with this frame's points first and the oldest frame's dropped). memory: the
    previous frame's (:func:`empty_memory` before the first)."""
    pts, _ = obstacle_points(cfg, intr, cam_pose, depth)
    memory = jnp.concatenate([pts[None], memory[:-1]], axis=0)
    paths, v = arcs(cfg, pos_xy, yaw, n_points)
    best = choose(cfg, paths, v, memory.reshape(-1, 2), goal_xy, radius)
    return jax.lax.dynamic_index_in_dim(paths, best, keepdims=False), memory
