"""Planning problems with exact ground truth: random maps, start/goal pairs, shortest paths.

``make_problems(seed, n)`` is reproducible from ``seed``: maps and endpoint draws come from
numpy generators seeded per problem, shortest paths from :mod:`dippest_jax.training.data.shortest`
(vmapped, in chunks, on whatever device JAX uses). Paths are resampled to <= 1 px spacing and
padded to ``max_points`` by repeating the goal; ``n_points`` says how many points are real.
"""

from __future__ import annotations

from functools import partial

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from dippest_jax.training.data.maps import FAMILIES, SIZE, make_map
from dippest_jax.training.data.shortest import distance_field, extract_path, resample

MIN_DIST = 20.0  # minimum Euclidean start-goal distance, px
MAX_LEN = 250  # maximum optimal path length, px (longer problems are redrawn)
MAX_POINTS = 256


FIELD_SCALE = 4.0  # stored distance fields: uint16 of round(cost * FIELD_SCALE)
FIELD_NONE = np.iinfo(np.uint16).max  # ... and this where unreachable or an obstacle


@partial(jax.jit, static_argnames=("max_len",))
def _fields(free, goals, max_len, weight=None):
    return jax.vmap(distance_field, in_axes=(0, 0, None, 0))(free, goals, max_len, weight)


@partial(jax.jit, static_argnames=("max_steps", "max_points"))
def _paths(free, dist, starts, max_steps, max_points, weight=None):
    def one(f, d, s, w):
        cells, n_cells = extract_path(f, d, s, max_steps, w)
        return resample(cells, n_cells, max_points)

    return jax.vmap(one)(free, dist, starts, weight)


def clearance_weight(free: np.ndarray, clearance: float) -> np.ndarray:
    """free [N, H, W] bool -> [N, H, W] float32 cell weights in [1, 1.5]: 1.5 next to an obstacle,
    falling linearly to 1 at ``clearance`` + 1 px from it (Euclidean distance transform), so a
    shortest path under these weights keeps off obstacles where the map leaves room."""
    out = np.ones(free.shape, np.float32)
    for i, f in enumerate(free):
        edt = cv2.distanceTransform(f.astype(np.uint8), cv2.DIST_L2, 5)
        out[i] = 1.0 + 0.5 * np.clip((clearance + 1.0 - edt) / clearance, 0.0, 1.0)
    return out


def _store_field(d: np.ndarray) -> np.ndarray:
    ok = np.isfinite(d)
    q = np.round(np.where(ok, d, 0.0) * FIELD_SCALE)
    return np.where(ok, np.minimum(q, FIELD_NONE - 1), FIELD_NONE).astype(np.uint16)


def field_values(stored) -> tuple:
    """Stored fields (uint16, see ``make_problems(fields=True)``) -> (cost float32, known bool)."""
    known = stored != FIELD_NONE
    return stored.astype(np.float32) / FIELD_SCALE, known


def _draw(seed: int, index: int, families, size: int = SIZE):
    rng = np.random.default_rng([seed, index])
    fam = int(rng.integers(len(families)))
    free = make_map(families[fam], rng, size)
    ys, xs = np.nonzero(free)
    if not len(xs):  # no free pixel (small maps only): a goal no start reaches, so redrawn
        return fam, free, np.zeros(2, np.int32), rng
    g = int(rng.integers(len(xs)))
    return fam, free, np.array([xs[g], ys[g]], np.int32), rng


def make_problems(
    seed: int,
    n: int,
    families=FAMILIES,
    min_dist: float = MIN_DIST,
    max_len: int = MAX_LEN,
    max_points: int = MAX_POINTS,
    chunk: int = 512,
    progress=None,
    clearance: float = 0.0,
    fields: bool = False,
    size: int = SIZE,
) -> dict[str, np.ndarray]:
    """n problems -> dict of numpy arrays:
    free [n, 100, 100] bool; start, goal [n, 2] float32 pixels (x = column, y = row);
    path [n, max_points, 2] float32 pixels; n_points [n] int32; length [n] float32 (optimal
    cost, octile); family [n] int32 (index into ``families``); index [n] int64 (the draw that
    produced the problem: problems are redrawn when no start lies in [min_dist, max_len]).

    ``clearance`` > 0 (px; training data): the path is the shortest under
    :func:`clearance_weight` cell weights instead of the plain octile one, so it keeps off
    obstacles where there is room; the problems (maps, endpoints, ``length``) are the same as
    with 0. ``fields``: also dist_start, dist_goal [n, 100, 100] uint16, the (weighted) cost
    from the start and to the goal of every pixel, stored as round(cost * FIELD_SCALE) and
    FIELD_NONE where unknown (:func:`field_values`). ``size``: maps of size x size px (the
    default 100 is the project's; smaller maps are for scaled-down experiments)."""
    families = tuple(families)
    keys = ["free", "start", "goal", "path", "n_points", "length", "family", "index"]
    if fields:
        keys += ["dist_start", "dist_goal"]
    out = {k: [] for k in keys}
    have, index = 0, 0
    while have < n:
        draws = [_draw(seed, index + i, families, size) for i in range(chunk)]
        free = np.stack([d[1] for d in draws])
        goals = np.stack([d[2] for d in draws])
        dist = np.asarray(_fields(jnp.asarray(free), jnp.asarray(goals), max_len))
        starts, keep = [], []
        for i, (_, _, g, rng) in enumerate(draws):
            ys, xs = np.nonzero(np.isfinite(dist[i]) & (dist[i] <= max_len))
            far = np.hypot(xs - g[0], ys - g[1]) >= min_dist
            if far.any():
                j = int(rng.choice(np.flatnonzero(far)))
                starts.append((xs[j], ys[j]))
                keep.append(i)
        keep = np.asarray(keep, np.int64)
        starts = np.asarray(starts, np.int32).reshape(-1, 2)
        if len(keep):
            fk, gk = jnp.asarray(free[keep]), jnp.asarray(goals[keep])
            sk = jnp.asarray(starts)
            if clearance > 0:
                weight = jnp.asarray(clearance_weight(free[keep], clearance))
                # weighted costs are at most 1.5 times the plain ones: twice the sweeps are exact
                d_goal = _fields(fk, gk, 2 * max_len, weight)
                path, n_pts, length = _paths(fk, d_goal, sk, 2 * max_len + 1, max_points, weight)
            else:
                weight, d_goal = None, jnp.asarray(dist[keep])
                path, n_pts, length = _paths(fk, d_goal, sk, max_len + 1, max_points)
            if fields:
                sweeps = 2 * max_len if clearance > 0 else max_len
                d_start = _fields(fk, sk, sweeps, weight)
                out["dist_start"].append(_store_field(np.asarray(d_start)))
                out["dist_goal"].append(_store_field(np.asarray(d_goal)))
            out["free"].append(free[keep])
            out["start"].append(starts.astype(np.float32))
            out["goal"].append(goals[keep].astype(np.float32))
            out["path"].append(np.asarray(path))
            out["n_points"].append(np.asarray(n_pts, np.int32))
            out["length"].append(dist[keep, starts[:, 1], starts[:, 0]].astype(np.float32))
            out["family"].append(np.asarray([draws[i][0] for i in keep], np.int32))
            out["index"].append(index + keep)
        have += len(keep)
        index += chunk
        if progress is not None:
            progress(min(have, n), n)
    return {k: np.concatenate(v)[:n] for k, v in out.items()}


def augment(free, start, goal, path, k):
    """One of the 8 label-exact symmetries of a square map: index k in 0..7 picks k // 2 quarter
    turns, then a horizontal flip when k is odd; applied to the map and the points alike.
    free [H, H] bool; start, goal [2]; path [T, 2] pixels (x, y); k int (may be traced)."""
    m = free.shape[0] - 1
    pts = jnp.concatenate([start[None], goal[None], path], axis=0)
    flip = lambda f, p: (f[:, ::-1], jnp.stack([m - p[:, 0], p[:, 1]], axis=-1))
    # jnp.rot90 (counter-clockwise) moves pixel (x, y) to (y, m - x)
    rot = lambda f, p: (jnp.rot90(f), jnp.stack([p[:, 1], m - p[:, 0]], axis=-1))
    variants, f, p = [], free, pts
    for _ in range(4):
        variants += [(f, p), flip(f, p)]
        f, p = rot(f, p)
    f = jnp.stack([v[0] for v in variants])[k]
    p = jnp.stack([v[1] for v in variants])[k]
    return f, p[0], p[1], p[2:]


__all__ = ["FAMILIES", "SIZE", "augment", "make_problems"]
