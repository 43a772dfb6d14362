"""DiPPeST's per-frame decisions (Sec. IV-B): intermediate waypoint, ROI statistics, local goal,
path step count. Pure functions for one environment; all shapes are static (masks, not
variable-length lists), so they jit and vmap.

Pixel coordinates are (x = column, y = row) of the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import flax.struct
import jax
import jax.numpy as jnp

LUMA = jnp.array([0.299, 0.587, 0.114], jnp.float32)


@dataclass(frozen=True)
class SelectionConfig:
    median_band: float = 0.15  # candidates: |dist - median| <= band * median (and >= 2 px)
    roi_margin: int = 6  # px added around the current-position / waypoint box
    roi_min_half: int = 4  # the ROI is at least (2 * this + 1) px on each side
    tau: float = 30.0  # intensity tolerance (eq. 6 prior band, and the path validity check)
    match_tol: float = 8.0  # |I - px_int| <= match_tol counts as "intensity px_int"
    alpha: float = 4.0  # eq. (7)


@flax.struct.dataclass
class Waypoint:
    index: jax.Array  # int, into the waypoint array
    point: jax.Array  # [2]
    ok: jax.Array  # bool: False when no waypoint is kept (caller falls back, e.g. to the goal)


def select_waypoint(cfg: SelectionConfig, current, waypoints, kept, goal) -> Waypoint:
    """current [2], waypoints [N, 2], kept [N] bool, goal [2] -> the intermediate waypoint.

    (a) eq. (3): d_i = ||p_curr - p_way[i]||; the median m of the kept d_i; candidates are kept
    waypoints with |d_i - m| <= max(2 px, median_band * m). (b) eq. (4), taken relative to the
    current position: sim_i = unit(p_way[i] - p_curr) . unit(g - p_curr), so sim = 1 means the
    waypoint lies straight towards the goal. The candidate with the highest sim wins; ties go to
    the distance closest to m, then the lower index.
    """
    d = jnp.linalg.norm(waypoints - current, axis=-1)  # eq. (3)
    big = jnp.finfo(jnp.float32).max
    # median of the kept distances (lower median for an even count)
    n_kept = jnp.sum(kept)
    order = jnp.sort(jnp.where(kept, d, big))
    med = order[jnp.maximum((n_kept - 1) // 2, 0)]
    band = jnp.maximum(2.0, cfg.median_band * med)
    cand = kept & (jnp.abs(d - med) <= band)
    unit = lambda v: v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-6)
    sim = unit(waypoints - current) @ unit(goal - current)  # eq. (4)
    score = jnp.where(cand, sim, -big)
    best = jnp.max(score)
    tie = cand & (score >= best - 1e-6)
    idx = jnp.argmin(jnp.where(tie, jnp.abs(d - med), big))
    return Waypoint(index=idx, point=waypoints[idx], ok=n_kept > 0)


def roi_mask(cfg: SelectionConfig, shape_hw, current, waypoint) -> jax.Array:
    """[H, W] bool: the axis-aligned box spanning current and waypoint, grown by roi_margin and
    to at least (2 * roi_min_half + 1) px a side, clipped to the frame (never empty)."""
    h, w = shape_hw
    lo = jnp.minimum(current, waypoint) - cfg.roi_margin
    hi = jnp.maximum(current, waypoint) + cfg.roi_margin
    mid = (lo + hi) / 2
    half = jnp.maximum((hi - lo) / 2, cfg.roi_min_half)
    lo = jnp.clip(jnp.round(mid - half), 0, jnp.array([w - 1, h - 1]))
    hi = jnp.clip(jnp.round(mid + half), 0, jnp.array([w - 1, h - 1]))
    yy, xx = jnp.mgrid[0:h, 0:w]
    return (xx >= lo[0]) & (xx <= hi[0]) & (yy >= lo[1]) & (yy <= hi[1])


@flax.struct.dataclass
class RoiStats:
    px_std: jax.Array  # [3] per channel, eq. (5)
    px_var: jax.Array  # mean over channels of px_std / 255
    px_int: jax.Array  # the selected intensity, eq. (6)
    goal: jax.Array  # [2] px*: the pixel of intensity px_int closest to the waypoint
    n_pixels: jax.Array


def roi_stats(cfg: SelectionConfig, frame_u8, mask, waypoint, prev_int) -> RoiStats:
    """frame [H, W, 3] uint8, mask [H, W] bool (non-empty), waypoint [2], prev_int: the previous
    frame's px_int, or a negative number for none.

    eq. (5): px_std per channel over the ROI; px_var = mean(px_std) / 255.
    eq. (6): px_int = the mode of the ROI's grey levels among those within tau of prev_int
    (the whole ROI when there is no prior or nothing lies within tau).
    px* = the ROI pixel with |grey - px_int| <= match_tol closest to the waypoint.
    """
    rgb = frame_u8.astype(jnp.float32)
    m = mask.astype(jnp.float32)
    n = jnp.maximum(jnp.sum(m), 1.0)
    mean = jnp.einsum("hw,hwc->c", m, rgb) / n
    std = jnp.sqrt(jnp.einsum("hw,hwc->c", m, (rgb - mean) ** 2) / n)  # eq. (5)
    grey = jnp.round(rgb @ LUMA)
    hist = jnp.zeros(256).at[grey.astype(jnp.int32).ravel()].add(m.ravel())
    levels = jnp.arange(256, dtype=jnp.float32)
    near = jnp.abs(levels - prev_int) <= cfg.tau
    prior_hist = jnp.where(near, hist, 0.0)
    use_prior = (prev_int >= 0) & (jnp.sum(prior_hist) > 0)
    px_int = jnp.argmax(jnp.where(use_prior, prior_hist, hist)).astype(jnp.float32)  # eq. (6)
    h, w = mask.shape
    yy, xx = jnp.mgrid[0:h, 0:w]
    match = mask & (jnp.abs(grey - px_int) <= cfg.match_tol)
    d2 = (xx - waypoint[0]) ** 2 + (yy - waypoint[1]) ** 2
    k = jnp.argmin(jnp.where(match, d2, jnp.inf).ravel())
    goal = jnp.stack([k % w, k // w]).astype(jnp.float32)
    return RoiStats(
        px_std=std, px_var=jnp.mean(std) / 255.0, px_int=px_int, goal=goal, n_pixels=jnp.sum(mask)
    )


def path_steps(cfg: SelectionConfig, px_d, px_var) -> jax.Array:
    """eq. (7): ps = px_d + alpha * exp(10 * px_var)."""
    return px_d + cfg.alpha * jnp.exp(10.0 * px_var)


def horizon_bucket(ps, buckets) -> jax.Array:
    """The smallest of the static ``buckets`` >= ps (the largest when none is): int32."""
    b = jnp.asarray(sorted(buckets), jnp.int32)
    i = jnp.searchsorted(b, jnp.ceil(ps).astype(jnp.int32))
    return b[jnp.minimum(i, len(buckets) - 1)]
