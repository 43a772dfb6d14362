"""Obstacle scenes as fixed-size arrays (static obstacle count, unused slots masked), randomised
from a key so they vmap over environments.

Primitives: boxes (axis-aligned in the floor plane, yaw 0), spheres, and vertical capsules
(``mjx.ray`` does not intersect cylinders, so capsules stand in for posts). Sizes are
half-extents for boxes, radius for spheres, (radius, half-height of the segment) for capsules.
"""

from __future__ import annotations

from dataclasses import dataclass

import flax.struct
import jax
import jax.numpy as jnp

BOX, SPHERE, CAPSULE = 0, 1, 2


@flax.struct.dataclass
class Scene:
    kind: jax.Array  # [K] int: BOX / SPHERE / CAPSULE
    pos: jax.Array  # [K, 3] centre (world, z up)
    size: jax.Array  # [K, 3] half extents (box) / (r, 0, 0) sphere / (r, half-len, 0) capsule
    colour: jax.Array  # [K, 3] in [0, 1]
    active: jax.Array  # [K] bool
    floor_colour: jax.Array  # [3]
    pads: jax.Array  # [P, 4] floor pads (x0, y0, x1, y1)
    pad_colour: jax.Array  # [P, 3]
    goal: jax.Array  # [2] goal on the floor (drawn as a marker disc)
    start: jax.Array  # [3] (x, y, yaw)
    vel: jax.Array  # [K, 2] floor-plane velocity, m/s (0 for static obstacles)


@dataclass(frozen=True)
class SceneConfig:
    n_obstacles: int = 25
    density: float = 0.5  # fraction of the slots in use
    arena: float = 6.0  # obstacles in [0, arena] x [-arena / 2, arena / 2]
    min_passage: float = 0.0  # m of clearance kept around the start-goal segment (0 = none)
    goal_distance: float = 5.0
    n_pads: int = 3
    # each pad's colour: the floor's plus a uniform offset per channel within +-c, c drawn per
    # scene uniformly in this range (wider: more colour in the ROI, the paper's Sec. V-A study)
    pad_contrast: tuple[float, float] = (0.15, 0.15)
    goal_radius: float = 0.15
    dynamic_fraction: float = 0.0  # share of the active obstacles that move (robots crossing)
    speed: tuple[float, float] = (0.2, 0.5)  # m/s, across the start-goal line (+-y)
    # static obstacles placed on the start-goal segment (evenly spaced along it, jittered), so
    # the straight line is blocked and a planner must detour; they take the first slots
    blockers: int = 0
    blocker_size: tuple[float, float] = (0.3, 0.5)  # m: radius / half extent, uniform
    # 0: each blocker is its slot's primitive, 0.6-1.0 m tall, which hides the goal behind it
    # from the head camera; > 0: every blocker is a box this many m tall (a low box keeps the
    # goal in view, as DiPPeST assumes: arXiv 2405.19232, Sec. V-B)
    blocker_height: float = 0.0


PRESETS = {
    "static_low": SceneConfig(density=0.2, min_passage=0.6),
    "static_medium": SceneConfig(density=0.45, min_passage=0.5),
    "static_high": SceneConfig(density=0.7, min_passage=0.4),
    # dynamic: a third of the obstacles cross the start-goal line like walking robots; the start
    # and goal are clear at t = 0 only
    "dynamic_low": SceneConfig(density=0.2, min_passage=0.6, dynamic_fraction=0.34),
    "dynamic_medium": SceneConfig(density=0.45, min_passage=0.5, dynamic_fraction=0.34),
    "dynamic_high": SceneConfig(density=0.7, min_passage=0.4, dynamic_fraction=0.34),
}


def make_scene_config(preset: str) -> SceneConfig:
    if preset not in PRESETS:
        raise ValueError(
            f"preset: unknown scene preset {preset!r}; expected one of {sorted(PRESETS)}"
        )
    return PRESETS[preset]


def _seg_dist(p, a, b):
    """Distance of points p [..., 2] to the segment a-b."""
    ab = b - a
    t = jnp.clip(jnp.sum((p - a) * ab, -1) / jnp.maximum(jnp.sum(ab * ab), 1e-9), 0.0, 1.0)
    return jnp.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def footprint_radius(kind, size):
    """Radius of each obstacle's floor footprint (boxes: the half-diagonal, conservative)."""
    return jnp.where(kind == BOX, jnp.hypot(size[:, 0], size[:, 1]), size[:, 0])


def random_scene(cfg: SceneConfig, key) -> Scene:
    k = jax.random.split(key, 12)
    n = cfg.n_obstacles
    kind = jax.random.randint(k[0], (n,), 0, 3)
    xy = jax.random.uniform(
        k[1],
        (n, 2),
        minval=jnp.array([0.8, -cfg.arena / 2]),
        maxval=jnp.array([cfg.arena, cfg.arena / 2]),
    )
    r = jax.random.uniform(k[2], (n,), minval=0.1, maxval=0.35)
    hx = jax.random.uniform(k[3], (n, 2), minval=0.1, maxval=0.4)
    h = jax.random.uniform(k[4], (n,), minval=0.2, maxval=0.5)
    size = jnp.where(
        (kind == BOX)[:, None],
        jnp.stack([hx[:, 0], hx[:, 1], h], -1),
        jnp.where(
            (kind == CAPSULE)[:, None],
            jnp.stack([r, h, 0 * r], -1),
            jnp.stack([r, 0 * r, 0 * r], -1),
        ),
    )
    z = jnp.where(kind == BOX, h, jnp.where(kind == CAPSULE, h + r, r))
    start = jnp.array([0.0, 0.0, 0.0])
    goal = jnp.array([cfg.goal_distance, 0.0]) + jax.random.uniform(
        k[5], (2,), minval=-0.5, maxval=0.5
    )
    active = jax.random.uniform(k[6], (n,)) < cfg.density
    # keep the start, the goal and (optionally) a passage along their segment free
    clear = _seg_dist(xy, start[:2], goal) - footprint_radius(kind, size)
    keep_free = jnp.minimum(
        jnp.linalg.norm(xy - start[:2], axis=-1), jnp.linalg.norm(xy - goal, axis=-1)
    ) - footprint_radius(kind, size)
    active = active & (keep_free > 0.5) & (clear > cfg.min_passage / 2)
    colour = jax.random.uniform(k[7], (n, 3), minval=0.05, maxval=0.6)
    floor = jax.random.uniform(k[8], (3,), minval=0.6, maxval=0.9)
    p0 = jax.random.uniform(
        k[9], (cfg.n_pads, 2), minval=jnp.array([0.0, -3.0]), maxval=jnp.array([6.0, 3.0])
    )
    pads = jnp.concatenate([p0, p0 + 0.8], -1)
    k_pad, k_con = jax.random.split(k[10])
    con = jax.random.uniform(k_con, (), minval=cfg.pad_contrast[0], maxval=cfg.pad_contrast[1])
    offset = jax.random.uniform(k_pad, (cfg.n_pads, 3), minval=-1.0, maxval=1.0)
    pad_colour = jnp.clip(floor + con * offset, 0, 1)
    kv = jax.random.split(k[11], 3)
    moving = jax.random.uniform(kv[0], (n,)) < cfg.dynamic_fraction
    speed = jax.random.uniform(kv[1], (n,), minval=cfg.speed[0], maxval=cfg.speed[1])
    sign = jnp.where(jax.random.bernoulli(kv[2], 0.5, (n,)), 1.0, -1.0)
    vel = jnp.where(moving[:, None], jnp.stack([0 * speed, sign * speed], -1), 0.0)
    if cfg.blockers:
        placed = _place_blockers(cfg, key, kind, xy, size, z, active, vel, start[:2], goal)
        kind, xy, size, z, active, vel = placed
    xyz = jnp.concatenate([xy, z[:, None]], -1)
    return Scene(kind, xyz, size, colour, active, floor, pads, pad_colour, goal, start, vel)


def _place_blockers(cfg: SceneConfig, key, kind, xy, size, z, active, vel, a, b):
    """The first ``cfg.blockers`` slots as static obstacles on the segment a-b: at fractions
    (j + 1) / (blockers + 1) of it (jittered by a fifth of the spacing), up to 0.15 m off it,
    sized uniformly in ``cfg.blocker_size`` (drawn from their own key: the other obstacles
    are those of the scene without blockers); boxes ``cfg.blocker_height`` m tall if it is
    set."""
    nb = cfg.blockers
    kb = jax.random.split(jax.random.fold_in(key, 7919), 4)
    f = (jnp.arange(nb) + 1.0) / (nb + 1) + jax.random.uniform(
        kb[0], (nb,), minval=-0.2, maxval=0.2
    ) / (nb + 1)
    d = b - a
    normal = jnp.stack([-d[1], d[0]]) / jnp.maximum(jnp.linalg.norm(d), 1e-9)
    side = jax.random.uniform(kb[1], (nb,), minval=-0.15, maxval=0.15)
    pos = a + f[:, None] * d + side[:, None] * normal
    r = jax.random.uniform(kb[2], (nb,), minval=cfg.blocker_size[0], maxval=cfg.blocker_size[1])
    h = jax.random.uniform(kb[3], (nb,), minval=0.3, maxval=0.5)
    kd = kind[:nb]
    if cfg.blocker_height > 0:  # low boxes
        kd = jnp.full_like(kd, BOX)
        h = jnp.full_like(h, cfg.blocker_height / 2)
        kind = kind.at[:nb].set(kd)
    sz = jnp.where(
        (kd == BOX)[:, None],
        jnp.stack([r, r, h], -1),
        jnp.where(
            (kd == CAPSULE)[:, None], jnp.stack([r, h, 0 * r], -1), jnp.stack([r, 0 * r, 0 * r], -1)
        ),
    )
    zb = jnp.where(kd == BOX, h, jnp.where(kd == CAPSULE, h + r, r))
    return (
        kind,
        xy.at[:nb].set(pos),
        size.at[:nb].set(sz),
        z.at[:nb].set(zb),
        active.at[:nb].set(True),
        vel.at[:nb].set(0.0),
    )


def scene_at(scene: Scene, t) -> Scene:
    """The scene at time t: every obstacle moved by vel * t in the floor plane."""
    xy = scene.pos[:, :2] + scene.vel * t
    return scene.replace(pos=jnp.concatenate([xy, scene.pos[:, 2:]], -1))
