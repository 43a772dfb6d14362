"""Exact 8-connected shortest paths on occupancy grids, in JAX (written for one map; vmap it).

Moves: 4 orthogonal (cost 1) and 4 diagonal (cost sqrt 2); a diagonal move is allowed only when
both orthogonal cells it passes are free (no corner cutting). ``distance_field`` runs synchronous
Bellman-Ford relaxation for ``max_len`` sweeps: after k sweeps every cell holds the cost of the
best path of at most k moves, and since each move costs >= 1, every cell whose true distance is
<= max_len is exact. ``tests/test_data.py`` checks the costs against networkx's Dijkstra.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

# (dy, dx, cost) for the 8 moves; order fixes tie-breaking in path extraction
MOVES = (
    (0, 1, 1.0),
    (1, 0, 1.0),
    (0, -1, 1.0),
    (-1, 0, 1.0),
    (1, 1, math.sqrt(2)),
    (1, -1, math.sqrt(2)),
    (-1, 1, math.sqrt(2)),
    (-1, -1, math.sqrt(2)),
)
INF = jnp.inf


def _shift(a, dy, dx, fill):
    """out[y, x] = a[y + dy, x + dx] (``fill`` outside)."""
    h, w = a.shape
    p = jnp.pad(a, 1, constant_values=fill)
    return jax.lax.dynamic_slice(p, (1 + dy, 1 + dx), (h, w))


def allowed_moves(free: jax.Array) -> jax.Array:
    """free [H, W] bool -> [8, H, W] bool: move k from (y, x) is allowed."""
    out = []
    for dy, dx, _ in MOVES:
        ok = free & _shift(free, dy, dx, False)
        if dy and dx:
            ok = ok & _shift(free, dy, 0, False) & _shift(free, 0, dx, False)
        out.append(ok)
    return jnp.stack(out)


def _move_costs(weight, moves=MOVES):
    """[8, H, W] cost of move k out of (y, x): its length times the mean of the two cells'
    weights (1 everywhere when ``weight`` is None)."""
    lens = jnp.array([c for *_, c in moves], jnp.float32)[:, None, None]
    if weight is None:
        return lens
    w = weight.astype(jnp.float32)
    return jnp.stack(
        [lens[k] * 0.5 * (w + _shift(w, dy, dx, 1.0)) for k, (dy, dx, _) in enumerate(moves)]
    )


def distance_field(free: jax.Array, goal: jax.Array, max_len: int, weight=None) -> jax.Array:
    """free [H, W] bool, goal [2] int (x, y) -> [H, W] float32 cost to the goal (inf where
    unreachable within max_len or an obstacle); exact wherever the result is <= max_len.
    weight [H, W] float >= 1 (optional): a move costs its length times the mean weight of the
    cells it joins (clearance-aware paths; each move still costs >= 1, so exactness holds)."""
    ok = allowed_moves(free)
    costs = _move_costs(weight)
    d0 = jnp.full(free.shape, INF, jnp.float32).at[goal[1], goal[0]].set(0.0)
    d0 = jnp.where(free, d0, INF)

    def sweep(_, d):
        cand = [
            jnp.where(ok[k], _shift(d, dy, dx, INF) + costs[k], INF)
            for k, (dy, dx, _) in enumerate(MOVES)
        ]
        return jnp.minimum(d, jnp.min(jnp.stack(cand), axis=0))

    return jax.lax.fori_loop(0, int(max_len) + 1, sweep, d0)


def extract_path(free: jax.Array, dist: jax.Array, start: jax.Array, max_steps: int, weight=None):
    """Greedy descent of an exact distance field from ``start`` [2] int (x, y) -> (cells
    [max_steps + 1, 2] int32 (x, y), padded with the goal; n_cells int). Each move takes the
    neighbour minimising cost + distance, which lies on a shortest path (``weight``: the
    field's cell weights, see :func:`distance_field`)."""
    ok = allowed_moves(free)
    moves = jnp.array([(dx, dy) for dy, dx, _ in MOVES], jnp.int32)
    costs = jnp.broadcast_to(_move_costs(weight), ok.shape)
    h, w = free.shape

    def step(p, _):
        x, y = p[0], p[1]
        nx = jnp.clip(x + moves[:, 0], 0, w - 1)
        ny = jnp.clip(y + moves[:, 1], 0, h - 1)
        val = jnp.where(ok[:, y, x], costs[:, y, x] + dist[ny, nx], INF)
        k = jnp.argmin(val)
        at_goal = dist[y, x] == 0
        nxt = jnp.where(at_goal | ~jnp.isfinite(val[k]), p, jnp.stack([nx[k], ny[k]]))
        return nxt, nxt

    start = start.astype(jnp.int32)
    _, cells = jax.lax.scan(step, start, None, length=max_steps)
    cells = jnp.concatenate([start[None], cells], axis=0)
    moved = jnp.any(cells[1:] != cells[:-1], axis=-1)
    return cells, 1 + jnp.sum(moved)


def resample(cells: jax.Array, n_cells: jax.Array, horizon: int):
    """Grid path -> ``horizon`` points, uniformly spaced along arc length at <= 1 px
    (n = ceil(length) + 1 points), then padded by repeating the goal. Returns (path [horizon, 2]
    float32, n_points int, length float)."""
    pts = cells.astype(jnp.float32)
    idx = jnp.arange(pts.shape[0])
    seg = jnp.linalg.norm(jnp.diff(pts, axis=0), axis=-1)
    seg = jnp.where(idx[1:] < n_cells, seg, 0.0)
    s = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg)])
    length = s[-1]
    n = jnp.minimum(jnp.ceil(length).astype(jnp.int32) + 1, horizon)
    j = jnp.arange(horizon, dtype=jnp.float32)
    u = jnp.minimum(j * length / jnp.maximum(n - 1, 1), length)
    # s is non-decreasing; interpolate x and y along it (repeated s values are zero-length steps)
    last = jnp.maximum(n_cells - 1, 0)
    s_valid = jnp.where(idx <= last, s, length + 1.0 + idx)  # strictly past the end
    k = jnp.clip(jnp.searchsorted(s_valid, u, side="right") - 1, 0, jnp.maximum(last - 1, 0))
    k1 = jnp.minimum(k + 1, last)
    span = s_valid[k1] - s_valid[k]
    t = jnp.where(span > 0, (u - s_valid[k]) / jnp.where(span > 0, span, 1.0), 0.0)
    path = pts[k] + (pts[k1] - pts[k]) * jnp.clip(t, 0.0, 1.0)[:, None]
    return path, n, length
