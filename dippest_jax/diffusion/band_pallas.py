"""The guidance's band steps as one Pallas kernel (``ExecConfig(band_impl="pallas")``).

:func:`dippest_jax.diffusion.guidance.descend` in XLA is a loop of ``iters`` band steps, each a
few tiny kernels (a gather of the field at the points, the update): with the shipped guidance
2,560 band steps a one-environment DiPPeST frame, bound by their launches, not their arithmetic
(``docs/speedups.md``). Here a path's whole descent is one program of one kernel: the points stay
in registers, each band step gathers the field's four bilinear taps straight from memory, and
the band term's neighbours (p_{i-1}, p_{i+1}) are read by masked sums over a [T, T] tile (a
register tensor has no shift in Triton). The arithmetic is :func:`descend`'s, step for step;
results equal it up to float rounding (``tests/test_guidance.py``). Written for Pallas' Triton
backend; elsewhere it runs in Pallas' interpreter (exact, slow). Triton's shapes are powers of
two: a path is padded to one (its last point repeated, never moved, read by no real point), and
a field's channels (2, or 8 with the progress term) are.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

NUM_WARPS = 4  # Triton warps per program (one program descends one path)
_LANES = 8  # the scalar row: scale


def _kernel(g, h: int, w: int, c: int, t: int, s_ref, f_ref, x_ref, y_ref, ox_ref, oy_ref):
    """One path of ``t`` points in refs padded to a power of two ``tp`` >= t."""
    tp = x_ref.shape[0]
    lane = jax.lax.broadcasted_iota(jnp.int32, (_LANES,), 0)
    scale = jnp.sum(jnp.where(lane == 0, s_ref[pl.ds(0, _LANES)], 0.0))
    i = jax.lax.broadcasted_iota(jnp.int32, (tp,), 0)
    inner = (i > 0) & (i < t - 1)
    tau = i.astype(jnp.float32) / max(t - 1, 1)
    ri = jax.lax.broadcasted_iota(jnp.int32, (tp, tp), 0)
    cj = jax.lax.broadcasted_iota(jnp.int32, (tp, tp), 1)
    nxt, prv = cj == ri + 1, cj == ri - 1

    def shifted(v, m):
        return jnp.sum(jnp.where(m, v[None, :], 0.0), axis=1)

    def body(_, q):
        x, y = q
        band_x = shifted(x, nxt) - 2.0 * x + shifted(x, prv)
        band_y = shifted(y, nxt) - 2.0 * y + shifted(y, prv)
        # guidance._sample_bilinear: clamped to the image, the border's value outside
        cx = jnp.clip(x, 0.0, w - 1.0)
        cy = jnp.clip(y, 0.0, h - 1.0)
        x0 = jnp.clip(jnp.floor(cx), 0, w - 2).astype(jnp.int32)
        y0 = jnp.clip(jnp.floor(cy), 0, h - 2).astype(jnp.int32)
        fx, fy = cx - x0.astype(jnp.float32), cy - y0.astype(jnp.float32)
        base = (y0 * w + x0) * c

        def tap(k):
            c00 = f_ref[base + k]
            c01 = f_ref[base + (c + k)]
            c10 = f_ref[base + (w * c + k)]
            c11 = f_ref[base + (w * c + c + k)]
            return (1 - fy) * ((1 - fx) * c00 + fx * c01) + fy * ((1 - fx) * c10 + fx * c11)

        gx, gy = tap(0), tap(1)
        if g.progress > 0:  # guidance._progress_grad
            a, b = tap(2), tap(3)
            r = (1.0 - tau) * a - tau * b
            gx = gx + g.progress * (2.0 * r * ((1.0 - tau) * tap(4) - tau * tap(6)))
            gy = gy + g.progress * (2.0 * r * ((1.0 - tau) * tap(5) - tau * tap(7)))
        x = jnp.where(inner, x + (-scale * gx + g.smooth * band_x), x)
        y = jnp.where(inner, y + (-scale * gy + g.smooth * band_y), y)
        return x, y

    x, y = jax.lax.fori_loop(0, g.iters, body, (x_ref[...], y_ref[...]))
    ox_ref[...] = x
    oy_ref[...] = y


def descend(g, field, p, scale=None, *, interpret: bool | None = None) -> jax.Array:
    """:func:`dippest_jax.diffusion.guidance.descend` in one kernel: field [H, W, C] (C = 2, or 8
    with ``g.progress``), p [T, 2] pixels (any T >= 2; padded inside) -> [T, 2] pixels; ``scale`` (a
    traced scalar) in place of ``g.scale``. ``interpret`` None: Pallas' interpreter off the
    GPU. Vmapped over paths, one program per path."""
    h, w, c = field.shape
    t = p.shape[0]
    want = 8 if g.progress > 0 else 2
    if c < want:
        raise ValueError(f"field: expected {want} channels for this guidance, got {c}")
    if t < 2:
        raise ValueError(f"p: expected a path of T >= 2 points, got shape {p.shape}")
    if h < 2 or w < 2:
        raise ValueError(f"field: expected at least 2 x 2 pixels, got {h} x {w}")
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    s = g.scale if scale is None else scale
    srow = jnp.zeros((_LANES,), jnp.float32).at[0].set(jnp.asarray(s, jnp.float32))
    flat = field[..., :want].astype(jnp.float32).reshape(-1)
    tp = 1 << (t - 1).bit_length()
    p = jnp.pad(p.astype(jnp.float32), ((0, tp - t), (0, 0)), mode="edge")
    kw = {}
    if not interpret:
        from jax.experimental.pallas import triton as pltriton

        kw["compiler_params"] = pltriton.CompilerParams(num_warps=NUM_WARPS, num_stages=1)
    kern = lambda *refs: _kernel(g, h, w, want, t, *refs)
    vec = jax.ShapeDtypeStruct((tp,), jnp.float32)
    ox, oy = pl.pallas_call(kern, out_shape=(vec, vec), grid=(1,), interpret=interpret, **kw)(
        srow, flat, p[:, 0], p[:, 1]
    )
    return jnp.stack([ox, oy], -1)[:t]
