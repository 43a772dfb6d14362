"""Pyramidal Lucas-Kanade as one Pallas kernel (``ExecConfig(tracker="pallas")``).

:func:`dippest_jax.planning.lk.track` in XLA is a few kernels per Newton iteration per level, and
its while loop reads every iteration's stop test back to the host: at one environment the
tracker took 1.7-1.9 ms of a 5.9 ms DiPPeST frame on an H100 (``docs/benchmarks.md``). Here a
whole track -- every level, every Newton iteration, the final error -- is one program per point
of one kernel; each program runs its own while loop on the GPU, so nothing waits for the host
and a converged point stops at once.

The arithmetic is :func:`dippest_jax.planning.lk.track_point`'s, step for step (eq. 2 of the paper
solved as Bouguet's iterative scheme, the conventions of ``cv2.calcOpticalFlowPyrLK``); results
equal it up to float summation order (``tests/test_lk.py``). A window of ``win_size`` pixels is
read as four shifted ``block`` x ``block`` tiles (``block`` the power of two >= ``win_size``,
Triton's shapes are powers of two) masked to the window; the pyramid's zero tail
(:attr:`LKConfig.tail`) keeps those reads inside the padded levels. The kernels are written for
Pallas' Triton backend; elsewhere they run in Pallas' interpreter (exact, slow).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from dippest_jax.planning.lk import _FLT_SCALE

NUM_WARPS = 4  # Triton warps per program (one program tracks one point)
_LANES = 8  # a point's row in the kernel's input and output: x, y (in); x, y, kept, err (out)


def _scalar(row, lane: int):
    idx = jax.lax.broadcasted_iota(jnp.int32, row.shape, 0)
    return jnp.sum(jnp.where(idx == lane, row, 0.0))


def _sum2(x):
    return jnp.sum(jnp.sum(x, axis=1), axis=0)


def _kernel(cfg, sizes, p_ref, *refs):
    """One program: track point ``program_id(0)`` through every level, coarse to fine (what
    :func:`dippest_jax.planning.lk.track_point` does for one point). refs: the previous pyramid's
    levels, dx, dy, the next pyramid's levels, out [N, _LANES]."""
    n_lvl = cfg.max_level + 1
    prev_l, prev_dx, prev_dy = refs[:n_lvl], refs[n_lvl : 2 * n_lvl], refs[2 * n_lvl : 3 * n_lvl]
    nxt_l, o_ref = refs[3 * n_lvl : 4 * n_lvl], refs[4 * n_lvl]

    win, pad, blk = cfg.win_size, cfg.pad, cfg.block
    half = (win - 1) * 0.5
    eps2 = cfg.epsilon**2
    i = pl.program_id(0)
    row = p_ref[i, pl.ds(0, _LANES)]
    px, py = _scalar(row, 0), _scalar(row, 1)
    r_idx = jax.lax.broadcasted_iota(jnp.int32, (blk, blk), 0)
    c_idx = jax.lax.broadcasted_iota(jnp.int32, (blk, blk), 1)
    in_win = (r_idx < win) & (c_idx < win)

    def window(ref, ix, iy, a, b):
        """lk._window: the bilinear window whose first sample is at (ix + a, iy + b)."""
        top = ref.shape[0] - blk - 1  # reads stay inside the buffer (points outside the level
        left = ref.shape[1] - blk - 1  # are clamped, as dynamic_slice does; their result unused)
        r0 = jnp.clip(iy + pad, 0, top)
        c0 = jnp.clip(ix + pad, 0, left)
        s00 = ref[pl.ds(r0, blk), pl.ds(c0, blk)]
        s01 = ref[pl.ds(r0, blk), pl.ds(c0 + 1, blk)]
        s10 = ref[pl.ds(r0 + 1, blk), pl.ds(c0, blk)]
        s11 = ref[pl.ds(r0 + 1, blk), pl.ds(c0 + 1, blk)]
        w = (1 - a) * (1 - b) * s00 + a * (1 - b) * s01 + (1 - a) * b * s10 + a * b * s11
        return jnp.where(in_win, w, 0.0)

    def outside(ix, iy, size):
        rows, cols = size
        return (ix < -win) | (ix >= cols) | (iy < -win) | (iy >= rows)

    scale = float(1 << cfg.max_level)
    gx, gy = px / scale, py / scale
    kept = jnp.int32(1)
    err = jnp.float32(0.0)
    for lvl in range(cfg.max_level, -1, -1):
        size = sizes[lvl]
        f = float(1 << lvl)
        plx, ply = px / f - half, py / f - half
        ipx, ipy = jnp.floor(plx).astype(jnp.int32), jnp.floor(ply).astype(jnp.int32)
        ax, ay = plx - ipx, ply - ipy
        bad = outside(ipx, ipy, size)
        iw = window(prev_l[lvl], ipx, ipy, ax, ay) * 32.0
        gix = window(prev_dx[lvl], ipx, ipy, ax, ay)
        giy = window(prev_dy[lvl], ipx, ipy, ax, ay)
        a11 = _sum2(gix * gix) * _FLT_SCALE
        a12 = _sum2(gix * giy) * _FLT_SCALE
        a22 = _sum2(giy * giy) * _FLT_SCALE
        det = a11 * a22 - a12 * a12
        min_eig = (a22 + a11 - jnp.sqrt((a11 - a22) ** 2 + 4.0 * a12 * a12)) / (2.0 * win * win)
        bad = bad | (min_eig < cfg.min_eig_threshold) | (det < jnp.finfo(jnp.float32).eps)
        inv = 1.0 / jnp.where(bad, 1.0, det)
        nref = nxt_l[lvl]

        def body(c, a11=a11, a12=a12, a22=a22, inv=inv, iw=iw, gix=gix, giy=giy, nref=nref,
                 size=size):  # fmt: skip
            j, qx, qy, pdx, pdy, _, lost = c
            qnx, qny = qx - half, qy - half
            iqx, iqy = jnp.floor(qnx).astype(jnp.int32), jnp.floor(qny).astype(jnp.int32)
            out = outside(iqx, iqy, size)
            jw = window(nref, iqx, iqy, qnx - iqx, qny - iqy) * 32.0
            diff = jw - iw
            b1 = _sum2(diff * gix) * _FLT_SCALE
            b2 = _sum2(diff * giy) * _FLT_SCALE
            dx = (a12 * b2 - a22 * b1) * inv
            dy = (a12 * b1 - a11 * b2) * inv
            nx, ny = qx + dx, qy + dy
            converged = dx * dx + dy * dy <= eps2
            osc = (j > 0) & (jnp.abs(dx + pdx) < 0.01) & (jnp.abs(dy + pdy) < 0.01)
            damp = osc & ~converged
            nx = jnp.where(damp, nx - 0.5 * dx, nx)
            ny = jnp.where(damp, ny - 0.5 * dy, ny)
            qx, qy = jnp.where(out, qx, nx), jnp.where(out, qy, ny)
            done = (out | converged | osc).astype(jnp.int32)
            return j + 1, qx, qy, dx, dy, done, lost | out.astype(jnp.int32)

        def cond(c):
            return (c[0] < cfg.max_iters) & (c[5] == 0)

        init = (jnp.int32(0), gx, gy, jnp.float32(0.0), jnp.float32(0.0),
                bad.astype(jnp.int32), jnp.int32(0))  # fmt: skip
        _, qx, qy, _, _, _, lost = jax.lax.while_loop(cond, body, init)
        qx, qy = jnp.where(bad, gx, qx), jnp.where(bad, gy, qy)
        if lvl == 0:
            kept = jnp.where(bad | (lost != 0), 0, 1)
            qnx, qny = qx - half, qy - half
            iqx, iqy = jnp.floor(qnx).astype(jnp.int32), jnp.floor(qny).astype(jnp.int32)
            jw = window(nref, iqx, iqy, qnx - iqx, qny - iqy) * 32.0
            err = _sum2(jnp.abs(jw - iw)) / (32.0 * win * win)
            if cfg.max_error is not None:
                kept = jnp.where(err <= cfg.max_error, kept, 0)
            gx, gy = qx, qy
        else:
            gx, gy = qx * 2.0, qy * 2.0
    lane = jax.lax.broadcasted_iota(jnp.int32, (_LANES,), 0)
    out_row = jnp.where(lane == 0, gx, 0.0)
    out_row = jnp.where(lane == 1, gy, out_row)
    out_row = jnp.where(lane == 2, kept.astype(jnp.float32), out_row)
    out_row = jnp.where(lane == 3, err, out_row)
    o_ref[i, pl.ds(0, _LANES)] = out_row


def track(cfg, prev, nxt, points, *, interpret: bool | None = None):
    """:func:`dippest_jax.planning.lk.track` in one kernel: points [N, 2] -> (points [N, 2], kept
    [N] bool, error [N]). ``interpret`` None: Pallas' interpreter off the GPU."""
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    n = points.shape[0]
    rows = jnp.pad(points.astype(jnp.float32), ((0, 0), (0, _LANES - 2)))
    extra = 2 * cfg.pad + cfg.tail
    for name, pyr in (("prev", prev), ("nxt", nxt)):
        for lvl, (arr, (h, w)) in enumerate(zip(pyr.levels, pyr.sizes, strict=True)):
            if arr.shape[-2:] != (h + extra, w + extra):
                raise ValueError(
                    f"{name}: level {lvl} is {tuple(arr.shape[-2:])}, expected "
                    f"{(h + extra, w + extra)}: build the pyramid with this LKConfig "
                    "(build_pyramid; win_size sets its padding)"
                )
    kw = {}
    if not interpret:
        from jax.experimental.pallas import triton as pltriton

        kw["compiler_params"] = pltriton.CompilerParams(num_warps=NUM_WARPS, num_stages=1)
    kern = lambda *refs: _kernel(cfg, prev.sizes, *refs)
    out = pl.pallas_call(
        kern,
        out_shape=jax.ShapeDtypeStruct((n, _LANES), jnp.float32),
        grid=(n,),
        interpret=interpret,
        **kw,
    )(rows, *prev.levels, *prev.dx, *prev.dy, *nxt.levels)
    return out[:, :2], out[:, 2] > 0.5, out[:, 3]
