"""One world interface for both locomotion modes (Brax / MuJoCo Playground style).

A *world* is the static description of an environment: an :class:`mjx_env.kinematic.EnvConfig`
(the kinematic base: the commanded twist is integrated exactly) or an :class:`mjx_env.legged.World`
(the trained Go1 policy walks the twist in MJX). Every world has the same three functions,
over one :class:`State`:

    reset(world, key, scene=None) -> State
    step(world, state, twist) -> State        # twist = (vx, vy, wz) in the body frame
    observe(world, state) -> (rgb [H, W, 3] uint8, depth [H, W] float32)

and :func:`camera_pose` (the head camera's world pose, for deprojecting plans onto the floor)
and :func:`env_config` (the world's ``EnvConfig``: scene, camera, time step). A closed loop
written against these (``dippest_jax.sim.planned``) runs in either mode unchanged.

The episode's outcome is one ``metrics`` dict with the same keys in both modes (:data:`METRICS`:
collided, reached, fell, failed, time_to_goal, path_length; the kinematic base never falls), all
sticky or accumulated; ``done`` ends the episode (reached, failed, fell or out of time) and
freezes it, so a batch can run on while its environments finish one by one.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from mjx_env.scene import Scene

METRICS = ("collided", "reached", "fell", "failed", "time_to_goal", "path_length")


@flax.struct.dataclass
class State:
    """pose [3] (x, y, yaw); scene; time (s); metrics {name: scalar} (:data:`METRICS`); done;
    physics: the legged mode's MJX / task state (None for the kinematic base); key: the legged
    policy's PRNG key (None for the kinematic base)."""

    pose: jax.Array
    scene: Scene
    time: jax.Array
    metrics: dict
    done: jax.Array
    physics: Any = None
    key: Any = None

    # the metrics by name, for reading (``state.collided`` is ``state.metrics["collided"]``)
    collided = property(lambda self: self.metrics["collided"])
    reached = property(lambda self: self.metrics["reached"])
    fell = property(lambda self: self.metrics["fell"])
    failed = property(lambda self: self.metrics["failed"])
    time_to_goal = property(lambda self: self.metrics["time_to_goal"])
    path_length = property(lambda self: self.metrics["path_length"])


def initial_metrics() -> dict:
    f = jnp.array(False)
    return {
        "collided": f,
        "reached": f,
        "fell": f,
        "failed": f,
        # strongly typed, as a step's outputs are: a weak-typed leaf in a reset's state makes a
        # jitted step compile a second time at its second call
        "time_to_goal": jnp.array(jnp.inf, jnp.float32),
        "path_length": jnp.zeros((), jnp.float32),
    }


def update_metrics(m: dict, *, pose, prev_pose, t, hit, at_goal, bad, fell=None) -> dict:
    """The metrics after a step to ``pose`` at time ``t``: collisions, goal, failure and fall
    are sticky, the time to goal is the first time it was reached, the path accumulates."""
    return {
        "collided": m["collided"] | hit,
        "reached": m["reached"] | at_goal,
        "fell": m["fell"] if fell is None else m["fell"] | fell,
        "failed": m["failed"] | bad,
        "time_to_goal": jnp.where(at_goal & ~m["reached"], t, m["time_to_goal"]),
        "path_length": m["path_length"] + jnp.linalg.norm(pose[:2] - prev_pose[:2]),
    }


def _legged(world) -> bool:
    return hasattr(world, "policy") and hasattr(world, "env")


def _mode(world):
    if _legged(world):
        from mjx_env import legged

        return legged
    from mjx_env import kinematic
    from mjx_env.kinematic import EnvConfig

    if not isinstance(world, EnvConfig):
        raise TypeError(
            f"world: expected an mjx_env.kinematic.EnvConfig or an mjx_env.legged.World, "
            f"got {type(world).__name__}"
        )
    return kinematic


def env_config(world):
    """The world's :class:`mjx_env.kinematic.EnvConfig`."""
    return world.env if _legged(world) else world


def reset(world, key, scene: Scene | None = None) -> State:
    return _mode(world).reset(world, key, scene)


def step(world, state: State, twist) -> State:
    return _mode(world).step(world, state, twist)


def observe(world, state: State):
    return _mode(world).observe(world, state)


def camera_pose(world, state: State):
    """The head camera's world pose (R, t) in this state."""
    return _mode(world).head_camera_pose(world, state)
