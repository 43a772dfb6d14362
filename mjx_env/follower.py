"""Velocity-command path follower: pure pursuit on a floor-plane path, plus the paper's
twist-command correction that keeps the global goal in view, and a stop at the goal (Sec. IV-C).
One robot; vmap over environments."""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp


@dataclass(frozen=True)
class FollowerConfig:
    lookahead: float = 0.5  # m
    vx_max: float = 0.8  # m/s
    vx_min: float = -0.5
    wz_max: float = 1.0  # rad/s
    slow_turn: float = 1.0  # vx scaled by 1 / (1 + slow_turn * |curvature| * lookahead)
    goal_fov: float = 0.6  # rad: beyond this bearing to the goal, the correction acts
    goal_gain: float = 0.8  # rad/s per rad of bearing beyond goal_fov
    stop_radius: float = 0.3  # m
    # beyond this bearing to the goal (rad) the robot turns in place toward it instead of
    # walking the path, so that a planner that plans in the camera image keeps the goal in
    # view (an extension of the twist correction above); None: off
    goal_turn: float | None = None

    def __post_init__(self):
        g = self.goal_turn
        if g is not None and (isinstance(g, bool) or not 0 < g <= math.pi):
            raise ValueError(f"goal_turn: expected a bearing in (0, pi] rad or None, got {g!r}")


def follow(cfg: FollowerConfig, path_xy, path_ok, pos_xy, yaw, goal_xy):
    """path_xy [T, 2] world (floor plane), path_ok [T] bool (deprojected points with valid depth),
    pos_xy [2], yaw, goal_xy [2] -> twist [3] = (vx, vy, wz), within the limits.

    Pure pursuit: the first valid path point after the closest one that is at least
    ``lookahead`` away (else the last valid point) at body-frame (x, y) gives curvature
    2 y / d^2; wz = vx * curvature. Twist correction:
    when the goal's bearing exceeds goal_fov, wz gains goal_gain * (bearing - goal_fov). Beyond
    ``goal_turn`` (when set) the robot turns in place toward the goal at wz_max. Within
    stop_radius of the goal, or with no valid path point, the command is zero (a safe stop).
    """
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    rel = path_xy - pos_xy
    body = jnp.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)
    dist = jnp.linalg.norm(body, axis=-1)
    # search ahead of the closest valid point only, so points already passed are never targets
    nearest = jnp.argmin(jnp.where(path_ok, dist, jnp.inf))
    ahead = path_ok & (jnp.arange(path_xy.shape[0]) >= nearest)
    far = ahead & (dist >= cfg.lookahead)
    last = path_xy.shape[0] - 1 - jnp.argmax(ahead[::-1])  # the last valid point
    idx = jnp.where(jnp.any(far), jnp.argmax(far), last)
    tx, ty = body[idx, 0], body[idx, 1]
    d2 = jnp.maximum(tx * tx + ty * ty, 1e-6)
    curv = 2.0 * ty / d2
    vx = cfg.vx_max / (1.0 + cfg.slow_turn * jnp.abs(curv) * cfg.lookahead)
    vx = jnp.where(tx < 0, 0.0, vx)  # target behind: turn in place
    wz = jnp.where(tx < 0, jnp.sign(ty) * cfg.wz_max, vx * curv)
    g = goal_xy - pos_xy
    bearing = jnp.arctan2(-s * g[0] + c * g[1], c * g[0] + s * g[1])
    excess = jnp.sign(bearing) * jnp.maximum(jnp.abs(bearing) - cfg.goal_fov, 0.0)
    wz = wz + cfg.goal_gain * excess
    vx = jnp.clip(vx, cfg.vx_min, cfg.vx_max)
    wz = jnp.clip(wz, -cfg.wz_max, cfg.wz_max)
    if cfg.goal_turn is not None:
        turn = jnp.abs(bearing) > cfg.goal_turn
        vx = jnp.where(turn, 0.0, vx)
        wz = jnp.where(turn, jnp.sign(bearing) * cfg.wz_max, wz)
    stop = (jnp.linalg.norm(g) < cfg.stop_radius) | ~jnp.any(path_ok)
    twist = jnp.stack([vx, jnp.zeros_like(vx), wz])
    return jnp.where(stop | ~jnp.all(jnp.isfinite(twist)), 0.0, twist)
