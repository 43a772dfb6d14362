"""Scoring paths on an occupancy image: pure functions, written for one path.

A path is valid when every segment stays in free pixels (checked at ``DENSE`` points per segment,
each rounded to its nearest pixel), its first point is within ``start_tol`` px of the start and its
last within ``goal_tol`` px of the goal.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from dippest_jax.model.api import FLOOR_MIN_CONTRAST

DENSE = 8  # points checked per segment (segments are ~1-2 px long, so this is sub-pixel)


def free_mask_from_image(image_u8, threshold: float = 0.5):
    """image [..., H, W, 3] uint8 -> [..., H, W] bool, True where luminance > threshold (white =
    free; luminance 0.299 R + 0.587 G + 0.114 B). Computed exactly, in integers, so that a NumPy
    image (answered with NumPy, on the host: no device program) and a JAX array give the same
    mask."""
    return _luma_int(image_u8) > math.floor(float(threshold) * 255_000)


def _luma_int(image_u8):
    """image [..., 3] uint8 -> [...] int32: 1000 * 255 * luminance, exact (NumPy or JAX as the
    image)."""
    xp = np if isinstance(image_u8, np.ndarray) else jnp
    rgb = image_u8.astype(xp.int32)
    return rgb[..., 0] * 299 + rgb[..., 1] * 587 + rgb[..., 2] * 114


def free_mask_floor_relative(image_u8, starts, goals, min_contrast: float = FLOOR_MIN_CONTRAST):
    """image [B, H, W, 3] uint8, starts/goals [B, 2] pixels (x = column, y = row) -> [B, H, W]
    bool: the free space as a network with ``LayoutConfig.image_input="floor"`` reads it
    (:func:`dippest_jax.model.floor_relative`): free where the luminance lies less than half the
    way from the floor's (the mean at the start and the goal pixels, nearest pixel) to the
    farthest pixel's (at least ``min_contrast``). On a black-and-white map with an obstacle this
    is :func:`free_mask_from_image`'s mask. Exact in integers, NumPy or JAX as the image."""
    xp = np if isinstance(image_u8, np.ndarray) else jnp
    lum = _luma_int(image_u8)
    _, h, w = lum.shape
    b = xp.arange(lum.shape[0])

    def at(p):
        px = xp.round(xp.asarray(p, dtype=xp.float32))
        x = xp.clip(px[:, 0], 0, w - 1).astype(xp.int32)
        y = xp.clip(px[:, 1], 0, h - 1).astype(xp.int32)
        return lum[b, y, x]

    floor2 = at(starts) + at(goals)  # twice the floor's luminance
    d2 = xp.abs(2 * lum - floor2[:, None, None])  # twice the distance
    m2 = xp.maximum(d2.max(axis=(1, 2)), 2 * math.ceil(min_contrast * 255_000))
    return 2 * d2 < m2[:, None, None]


def default_free_masks(cfg, images_u8, starts, goals):
    """The occupancy a planner of model config ``cfg`` scores its paths on when its call gives
    none: luminance > 0.5 (:func:`free_mask_from_image`) for the paper's input, the
    floor-relative mask (:func:`free_mask_floor_relative`) for ``image_input="floor"``."""
    if cfg.layout.image_input == "floor":
        return free_mask_floor_relative(images_u8, starts, goals)
    return free_mask_from_image(images_u8)


def densify(path: jax.Array, n: int = DENSE) -> jax.Array:
    """path [T, 2] -> [(T - 1) * n + 1, 2], ``n`` evenly spaced points on every segment."""
    a, b = path[:-1], path[1:]
    w = jnp.arange(n, dtype=path.dtype)[None, :, None] / n
    pts = (a[:, None, :] * (1 - w) + b[:, None, :] * w).reshape(-1, 2)
    return jnp.concatenate([pts, path[-1:]], axis=0)


def free_points(free: jax.Array, path: jax.Array) -> jax.Array:
    """free [H, W] bool, path [T, 2] pixels (x = column, y = row) -> [(T - 1) * DENSE + 1] bool:
    each dense point is finite, inside the image and on a free pixel (a NaN point is never
    free: its integer cast is arbitrary)."""
    h, w = free.shape
    dense = densify(path)
    pts = jnp.round(jnp.where(jnp.isfinite(dense), dense, -1.0)).astype(jnp.int32)
    inside = (pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)
    x = jnp.clip(pts[:, 0], 0, w - 1)
    y = jnp.clip(pts[:, 1], 0, h - 1)
    return inside & free[y, x]


def free_fraction(free: jax.Array, path: jax.Array) -> jax.Array:
    """Fraction of :func:`free_points` that are free (1.0 only when all are)."""
    ok = free_points(free, path)
    return jnp.where(jnp.all(ok), 1.0, jnp.mean(ok))


def path_length(path: jax.Array) -> jax.Array:
    """path [T, 2] -> sum of segment lengths."""
    return jnp.sum(jnp.linalg.norm(jnp.diff(path, axis=0), axis=-1))


def score_path(free, path, start, goal, start_tol: float = 2.0, goal_tol: float = 3.0):
    """-> dict(valid, collision_free, free_fraction, length, start_err, goal_err) for one path."""
    ok = free_points(free, path)
    collision_free = jnp.all(ok)
    frac = jnp.where(collision_free, 1.0, jnp.mean(ok))
    start_err = jnp.linalg.norm(path[0] - start)
    goal_err = jnp.linalg.norm(path[-1] - goal)
    return {
        "valid": collision_free & (start_err <= start_tol) & (goal_err <= goal_tol),
        "collision_free": collision_free,
        "free_fraction": frac,
        "length": path_length(path),
        "start_err": start_err,
        "goal_err": goal_err,
    }


def select_best(valid, lengths, free_frac):
    """valid/lengths/free_frac [S] -> index of the shortest valid sample; when none is valid, the
    sample with the largest free fraction (ties: shortest)."""
    big = jnp.finfo(jnp.float32).max
    best_valid = jnp.argmin(jnp.where(valid, lengths, big))
    fallback = jnp.lexsort((lengths, -free_frac))[0]
    return jnp.where(jnp.any(valid), best_valid, fallback)


score_paths = jax.vmap(score_path, in_axes=(None, 0, None, None, None, None))


def diagnose_problem(free, start, goal) -> str | None:
    """Why no valid path can exist for one problem, or None when one may: ``free`` [H, W] bool,
    ``start``, ``goal`` (x, y) pixels, rounded as :func:`free_points` rounds them. A path is
    proven impossible when the two pixels lie in different 4-connected free regions: those are
    exactly the sets the exact planner (8 moves, no corner cutting) can reach."""
    import cv2
    import numpy as np

    free = np.asarray(free, bool)
    h, w = free.shape
    cells = []
    for name, p in (("start", start), ("goal", goal)):
        x, y = (int(np.round(float(v))) for v in p)
        if not (0 <= x < w and 0 <= y < h):
            return f"the {name} ({x}, {y}) lies outside the {w}x{h} map"
        if not free[y, x]:
            return f"the {name} ({x}, {y}) lies on an obstacle pixel"
        cells.append((y, x))
    _, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
    (ys, xs), (yg, xg) = cells
    if labels[ys, xs] != labels[yg, xg]:
        return "no free path exists: the start and the goal lie in separate free regions"
    return None
