"""Robot-obstacle contact for the MJX Go1 in the primitive scenes, analytically.

The scene's obstacles are not bodies of the MJX model (scenes are randomised per environment,
while an MJX model's geoms are fixed); instead every collision geom of the Go1 except the floor
(the trunk box, the thigh and calf capsules, the foot spheres) is covered by spheres in its own
frame, and their signed distances to the obstacles (exact box / sphere / vertical-capsule
distance functions of :mod:`mjx_env.scene`) are evaluated from MJX's geom poses. A clearance
below zero is a contact, and a negative one is also how deep the robot penetrates; obstacles do
not push back (the episode is marked ``collided``, as in the kinematic mode).

Covering: a capsule of radius r and half-length l by 5 spheres of radius r on its axis (exact
along the axis, at most r (1 - cos) ~ 0.3 mm short between spheres for the Go1's legs); a sphere
by itself; a box by two rows of 5 spheres along its longest axis with the radius of its
smallest half-extent (the trunk: within 1 cm of the box at its corners).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_env.scene import BOX, CAPSULE, Scene

_SPHERE, _CAPSULE, _BOX = 2, 3, 6  # mujoco.mjtGeom values


def robot_spheres(mj_model, n_axis: int = 5):
    """(geom ids [M] int, offsets [M, 3] in the geom frame, radii [M]) covering every geom of
    ``mj_model`` that is not on the world body (the floor)."""
    ids, offs, radii = [], [], []
    for g in range(mj_model.ngeom):
        if mj_model.geom_bodyid[g] == 0:
            continue
        t, size = int(mj_model.geom_type[g]), np.asarray(mj_model.geom_size[g])
        if t == _SPHERE:
            pts, r = np.zeros((1, 3)), size[0]
        elif t == _CAPSULE:
            z = np.linspace(-size[1], size[1], n_axis)
            pts, r = np.stack([0 * z, 0 * z, z], -1), size[0]
        elif t == _BOX:
            lo, mid, ax = np.argsort(size)  # smallest, middle, longest half-extent
            r = float(size[lo])
            along = np.linspace(-(size[ax] - r), size[ax] - r, n_axis)
            pts = []
            for m in (-(size[mid] - r), size[mid] - r):
                p = np.zeros((n_axis, 3))
                p[:, ax], p[:, mid] = along, m
                pts.append(p)
            pts = np.concatenate(pts)
        else:
            raise ValueError(f"mj_model: geom {g} has type {t}; expected sphere, capsule or box")
        ids += [g] * len(pts)
        offs.append(pts)
        radii += [r] * len(pts)
    return np.array(ids), np.concatenate(offs).astype(np.float32), np.array(radii, np.float32)


def obstacle_sdf(scene: Scene, pts) -> jax.Array:
    """Signed distance [M, K] from points [M, 3] to each obstacle (inactive ones: +inf)."""
    d = pts[:, None, :] - scene.pos[None]  # [M, K, 3]
    q = jnp.abs(d) - scene.size[None]
    box = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1) + jnp.minimum(jnp.max(q, axis=-1), 0.0)
    r = scene.size[None, :, 0]
    sphere = jnp.linalg.norm(d, axis=-1) - r
    dz = d[..., 2] - jnp.clip(d[..., 2], -scene.size[None, :, 1], scene.size[None, :, 1])
    capsule = jnp.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2 + dz**2) - r
    kind = scene.kind[None]
    out = jnp.where(kind == BOX, box, jnp.where(kind == CAPSULE, capsule, sphere))
    return jnp.where(scene.active[None], out, jnp.inf)


def robot_clearance(spheres, geom_xpos, geom_xmat, scene: Scene) -> jax.Array:
    """The smallest signed distance between the robot's covering spheres (posed by MJX's
    ``geom_xpos`` [G, 3] and ``geom_xmat`` [G, 3, 3]) and the scene's obstacles."""
    ids, offs, radii = spheres
    pts = geom_xpos[ids] + jnp.einsum("mij,mj->mi", geom_xmat[ids], jnp.asarray(offs))
    return jnp.min(obstacle_sdf(scene, pts) - jnp.asarray(radii)[:, None])
