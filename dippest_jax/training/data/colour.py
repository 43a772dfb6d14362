"""Colour augmentation of black/white maps (pure JAX, one map; vmap it).

Random floor and obstacle colours whose luminance differs by at least ``min_contrast``, plus
``n_pads`` floor pads: rectangles of free space painted another floor-like colour (same side of
the contrast as the floor). The occupancy, and so the path label, is unchanged.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

LUMA = jnp.array([0.299, 0.587, 0.114], jnp.float32)


def _colour_with_luma(key, luma):
    """A random RGB colour with the given luminance (clipped to the RGB cube)."""
    c = jax.random.uniform(key, (3,))
    c = c - (c @ LUMA) + luma
    return jnp.clip(c, 0.0, 1.0)


def colourise(free, key, min_contrast: float = 0.25, max_contrast: float = 0.6, n_pads: int = 3):
    """free [H, W] bool -> image [H, W, 3] float32 in [0, 1]."""
    h, w = free.shape
    k = jax.random.split(key, 8)
    contrast = jax.random.uniform(k[0], (), minval=min_contrast, maxval=max_contrast)
    floor_l = jax.random.uniform(k[1], (), minval=0.0, maxval=1.0)
    # obstacles darker or brighter than the floor, whichever fits in [0, 1]
    darker = (floor_l - contrast >= 0.0) & ((floor_l + contrast > 1.0) | jax.random.bernoulli(k[2]))
    obst_l = jnp.where(darker, floor_l - contrast, floor_l + contrast)
    floor = _colour_with_luma(k[3], floor_l)
    obst = _colour_with_luma(k[4], obst_l)
    img = jnp.where(free[..., None], floor, obst)
    yy, xx = jnp.mgrid[0:h, 0:w]

    def pad(img, kp):
        a, b, c = jax.random.split(kp, 3)
        x0, y0 = jax.random.randint(a, (2,), 0, jnp.array([w, h]))
        pw, ph = jax.random.randint(b, (2,), 8, 40)
        # a pad's luminance stays within a third of the contrast of the floor's
        lum = floor_l + jax.random.uniform(c, (), minval=-1.0, maxval=1.0) * contrast / 3
        col = _colour_with_luma(jax.random.fold_in(c, 1), jnp.clip(lum, 0.0, 1.0))
        inside = (xx >= x0) & (xx < x0 + pw) & (yy >= y0) & (yy < y0 + ph) & free
        return jnp.where(inside[..., None], col, img), None

    img, _ = jax.lax.scan(pad, img, jax.random.split(k[5], n_pads))
    return img.astype(jnp.float32)
