"""Pure-JAX ray caster for the head camera: RGB + metric depth of a :class:`~mjx_env.scene.Scene`.

Each pixel's ray (pinhole, through the pixel centre) is intersected with the floor (z = 0) and
every active primitive; the nearest hit is shaded with an ambient + Lambert term. Depth is the
camera-frame z of the hit (as a RealSense reports it), 0 where the ray hits nothing within
``max_depth``. Written for one image; vmap over environments.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_env.camera import Intrinsics
from mjx_env.scene import BOX, CAPSULE, SPHERE, Scene

LIGHT = jnp.array([0.3, 0.2, 0.93]) / jnp.linalg.norm(jnp.array([0.3, 0.2, 0.93]))
SKY = jnp.array([0.75, 0.85, 0.95])
GOAL_COLOUR = jnp.array([0.9, 0.1, 0.1])
INF = 1e9


def _sphere_t(o, d, c, r):
    oc = o - c
    a = d @ d
    b = 2 * oc @ d
    cc = oc @ oc - r * r
    disc = b * b - 4 * a * cc
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    t0 = (-b - sq) / (2 * a)
    t1 = (-b + sq) / (2 * a)
    t = jnp.where(t0 > 1e-6, t0, t1)
    return jnp.where((disc >= 0) & (t > 1e-6), t, INF)


def _box_t(o, d, c, h):
    inv = 1.0 / jnp.where(jnp.abs(d) < 1e-12, 1e-12, d)
    t1 = (c - h - o) * inv
    t2 = (c + h - o) * inv
    tmin = jnp.max(jnp.minimum(t1, t2))
    tmax = jnp.min(jnp.maximum(t1, t2))
    t = jnp.where(tmin > 1e-6, tmin, tmax)
    return jnp.where((tmax >= tmin) & (t > 1e-6), t, INF)


def _capsule_t(o, d, c, r, hl):
    # infinite vertical cylinder, clipped to the segment's height, plus the two end spheres
    dx, ox = d[:2], o[:2] - c[:2]
    a = dx @ dx
    b = 2 * ox @ dx
    cc = ox @ ox - r * r
    disc = b * b - 4 * a * cc
    t = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / (2 * jnp.maximum(a, 1e-12))
    z = o[2] + t * d[2]
    t_cyl = jnp.where((disc >= 0) & (t > 1e-6) & (jnp.abs(z - c[2]) <= hl), t, INF)
    up = jnp.array([0.0, 0.0, 1.0]) * hl
    return jnp.minimum(t_cyl, jnp.minimum(_sphere_t(o, d, c + up, r), _sphere_t(o, d, c - up, r)))


def _normal(kind, p, c, size):
    n_s = (p - c) / jnp.maximum(size[0], 1e-9)
    q = (p - c) / jnp.maximum(size, 1e-9)
    ax = jnp.argmax(jnp.abs(q))
    n_b = jax.nn.one_hot(ax, 3) * jnp.sign(q[ax])
    seg = c + jnp.array([0.0, 0.0, jnp.clip(p[2] - c[2], -size[1], size[1])])
    n_c = (p - seg) / jnp.maximum(size[0], 1e-9)
    n = jnp.where(kind == BOX, n_b, jnp.where(kind == CAPSULE, n_c, n_s))
    return n / jnp.maximum(jnp.linalg.norm(n), 1e-9)


def render(intr: Intrinsics, pose, scene: Scene, max_depth: float = 10.0, goal_radius=0.15):
    """pose (R camera-to-world [3, 3], t [3]) -> (rgb [H, W, 3] uint8, depth [H, W] float32)."""
    r_cw, origin = pose
    v, u = jnp.mgrid[0 : intr.height, 0 : intr.width]
    # pixel centres; camera-frame direction with z = 1, so the ray parameter is the depth
    dirs_cam = jnp.stack(
        [(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, jnp.ones(u.shape)], -1
    ).astype(jnp.float32)
    dirs = dirs_cam @ r_cw.T

    def pixel(d):
        t_obj = jax.vmap(
            lambda k, c, s: jnp.where(
                k == BOX,
                _box_t(origin, d, c, s),
                jnp.where(
                    k == SPHERE, _sphere_t(origin, d, c, s[0]), _capsule_t(origin, d, c, s[0], s[1])
                ),
            )
        )(scene.kind, scene.pos, scene.size)
        t_obj = jnp.where(scene.active, t_obj, INF)
        i = jnp.argmin(t_obj)
        t_o = t_obj[i]
        t_f = jnp.where(d[2] < -1e-9, -origin[2] / jnp.where(d[2] < -1e-9, d[2], -1.0), INF)
        t = jnp.minimum(t_o, t_f)
        p = origin + t * d
        n_obj = _normal(scene.kind[i], p, scene.pos[i], scene.size[i])
        shade_o = scene.colour[i] * (0.35 + 0.65 * jnp.maximum(n_obj @ LIGHT, 0.0))
        in_pad = (
            (p[0] >= scene.pads[:, 0])
            & (p[0] <= scene.pads[:, 2])
            & (p[1] >= scene.pads[:, 1])
            & (p[1] <= scene.pads[:, 3])
        )
        floor_c = jnp.where(
            jnp.any(in_pad), scene.pad_colour[jnp.argmax(in_pad)], scene.floor_colour
        )
        floor_c = jnp.where(
            jnp.linalg.norm(p[:2] - scene.goal) <= goal_radius, GOAL_COLOUR, floor_c
        )
        shade_f = floor_c * (0.35 + 0.65 * LIGHT[2])
        hit = t < max_depth
        col = jnp.where(t_o < t_f, shade_o, shade_f)
        return jnp.where(hit, col, SKY), jnp.where(hit, t, 0.0)

    rgb, depth = jax.vmap(jax.vmap(pixel))(dirs)
    return jnp.round(jnp.clip(rgb, 0, 1) * 255).astype(jnp.uint8), depth.astype(jnp.float32)
