"""Environments split over the devices of a mesh, for ``make_batched(mesh=)`` and
``make_rollout(mesh=)``. The world stands alone (it imports nothing of ``dippest_jax``), so this
one primitive lives here and ``dippest_jax.parallel.shard_envs`` calls it; build the mesh with
``dippest_jax.parallel.env_mesh`` or any ``jax.sharding.Mesh`` with a single axis ``"envs"``."""

from __future__ import annotations

import jax
from jax.sharding import Mesh, PartitionSpec

ENVS = "envs"


def shard_envs(fn, mesh: Mesh, batched: tuple[bool, ...]):
    """``fn(*args)`` with the arguments marked True split along their leading axis over
    ``mesh``'s ``"envs"`` axis and the others replicated; every output is split along its
    leading axis. The per-device body is ``fn`` itself on the local slice, jitted."""
    if not isinstance(mesh, Mesh) or tuple(mesh.axis_names) != (ENVS,):
        raise ValueError(
            f"mesh: expected a jax.sharding.Mesh with the one axis {ENVS!r} "
            f"(dippest_jax.parallel.env_mesh), got {mesh!r}"
        )
    spec = lambda b: PartitionSpec(ENVS) if b else PartitionSpec()
    body = jax.shard_map(
        fn,
        mesh=mesh,
        in_specs=tuple(spec(b) for b in batched),
        out_specs=PartitionSpec(ENVS),
        check_vma=False,
    )
    return jax.jit(body)
