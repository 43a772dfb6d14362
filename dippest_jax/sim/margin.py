"""A robot-width margin for plans drawn on a camera image (an extension; not in the paper).

DiPPeST plans in pixels and its validity check accepts a path whose pixels are free, so a plan
may run along an obstacle's edge; a robot of radius r walking it touches the obstacle
(``docs/simulation.md``, "A goal in view"). :func:`inflate` widens every obstacle in the image
by ``margin`` metres on the floor before the planner sees it, from the depth image and the
camera's pose: every pixel whose point lies higher than ``min_height`` above the floor is an
obstacle pixel; their points, dropped onto the floor, mark the cells of a top-down grid
(``cell`` m, ``extent`` m around the camera) that a disc of ``margin`` then widens; every floor
pixel whose point falls in a marked cell is painted in the obstacles' mean colour. The margin
is thus measured on the floor, as the robot's width is: an obstacle grows by more pixels near
the robot than far away, and the floor behind a low obstacle stays as it is beyond the margin.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_env.camera import Intrinsics, cam_to_world, deproject


def obstacle_pixels(intr: Intrinsics, pose, depth, min_height: float = 0.03):
    """depth [H, W] (camera z, m; inf or <= 0 where nothing was hit), the camera's world pose
    (R, t) -> (obstacle [H, W] bool: the pixels whose point lies more than ``min_height``
    above the floor (world z = 0), floor [H, W] bool: the other pixels that hit something,
    points [H, W, 3] world)."""
    h, w = depth.shape
    vv, uu = jnp.meshgrid(jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32),
                          indexing="ij")  # fmt: skip
    ok = jnp.isfinite(depth) & (depth > 0)
    p = cam_to_world(pose, deproject(intr, jnp.stack([uu, vv], -1), jnp.where(ok, depth, 1.0)))
    high = p[..., 2] > min_height
    return ok & high, ok & ~high, p


def _disc(r: int) -> jnp.ndarray:
    yy, xx = jnp.mgrid[-r : r + 1, -r : r + 1]
    return (yy * yy + xx * xx <= r * r).astype(jnp.float32)


def inflate(intr: Intrinsics, pose, rgb, depth, margin: float, min_height: float = 0.03,
            cell: float = 0.05, extent: float = 8.0):  # fmt: skip
    """rgb [H, W, 3] uint8, depth [H, W], the camera's pose (R, t) -> (rgb with every obstacle
    widened by ``margin`` m on the floor, the widened obstacle mask [H, W] bool). ``margin``
    0: rgb unchanged (the mask: the obstacle pixels). Floor farther than ``extent`` m from the
    camera (in x or y) is never painted."""
    if margin < 0:
        raise ValueError(f"margin: expected a distance in m >= 0, got {margin!r}")
    if not (cell > 0 and extent > cell):
        raise ValueError(f"cell, extent: expected 0 < cell < extent, got {cell!r}, {extent!r}")
    obst, floor, pts = obstacle_pixels(intr, pose, depth, min_height)
    if margin == 0:
        return rgb, obst
    n = int(round(2 * extent / cell))
    origin = pose[1][:2] - extent

    ij = jnp.floor((pts[..., :2] - origin) / cell).astype(jnp.int32)  # each pixel's cell
    inside = jnp.all((ij >= 0) & (ij < n), -1)
    mark = (obst & inside).reshape(-1).astype(jnp.float32)
    flat = jnp.clip(ij[..., 1], 0, n - 1) * n + jnp.clip(ij[..., 0], 0, n - 1)  # row y, col x
    grid = jnp.zeros((n * n,), jnp.float32).at[flat.reshape(-1)].max(mark).reshape(n, n)
    r = max(1, int(round(margin / cell)))
    near = jax.lax.conv_general_dilated(grid[None, None], _disc(r)[None, None], (1, 1), "SAME")
    near = near[0, 0] > 0.5
    paint = floor & inside & near.reshape(-1)[flat]
    k = jnp.maximum(jnp.sum(obst), 1)
    colour = jnp.sum(jnp.where(obst[..., None], rgb.astype(jnp.float32), 0.0), (0, 1)) / k
    out = jnp.where(paint[..., None], jnp.round(colour).astype(rgb.dtype), rgb)
    return out, obst | paint


__all__ = ["inflate", "obstacle_pixels"]
