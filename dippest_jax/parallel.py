"""Planning and simulation sharded over devices (and hosts) with ``jax.sharding``.

One ``Mesh`` over a single ``"envs"`` axis holds every device taking part; batched inputs are
split along their leading (problem / environment) axis with ``NamedSharding(mesh, P("envs"))``
and the network weights are replicated. Work per problem is independent, so the per-device
program is the one-device program on ``batch / n_devices`` problems (``jax.shard_map``): no
communication inside the step, and the same code runs unchanged on one device (a mesh of one).

Results equal the unsharded ones for the same keys up to float rounding (each GPU runs the
same kernels on a smaller batch; the PRNG is counter-based, so the noise does not depend on
where a problem runs). ``tests/test_parallel.py`` checks this on 4 CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=4``).

Several hosts: call :func:`initialize_distributed` first in every process (it wraps
``jax.distributed.initialize``); ``jax.devices()`` then lists every host's devices, the mesh
spans them all, and each process passes its own slice of the batch to :func:`shard_batch`
(``jax.make_array_from_process_local_data``).
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

ENVS = "envs"
_DIST_ENV = ("DIPPEST_COORDINATOR", "DIPPEST_NUM_PROCESSES", "DIPPEST_PROCESS_ID")


def initialize_distributed(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> bool:
    """Join a multi-host run through ``jax.distributed.initialize``. Arguments default to
    ``$DIPPEST_COORDINATOR`` (host:port), ``$DIPPEST_NUM_PROCESSES`` and ``$DIPPEST_PROCESS_ID``;
    with none of them set (and no arguments) nothing is done and False is returned, so one
    process on one host needs no configuration. ``DIPPEST_COORDINATOR=auto`` lets JAX detect
    the cluster itself (SLURM, Open MPI, Cloud TPU). Returns True once initialised."""
    env = {k: os.environ.get(k) for k in _DIST_ENV}
    addr = coordinator_address or env["DIPPEST_COORDINATOR"]
    if addr is None and num_processes is None and process_id is None:
        return False
    if addr == "auto":
        jax.distributed.initialize()
        return True
    n = num_processes if num_processes is not None else env["DIPPEST_NUM_PROCESSES"]
    pid = process_id if process_id is not None else env["DIPPEST_PROCESS_ID"]
    if addr is None or n is None or pid is None:
        raise ValueError(
            "initialize_distributed: expected coordinator_address, num_processes and "
            "process_id (or $DIPPEST_COORDINATOR, $DIPPEST_NUM_PROCESSES, $DIPPEST_PROCESS_ID) "
            f"all set, got {addr!r}, {n!r}, {pid!r}"
        )
    jax.distributed.initialize(addr, int(n), int(pid))
    return True


def env_mesh(n_devices: int | None = None, devices=None) -> Mesh:
    """A 1-D mesh over the ``"envs"`` axis: ``devices`` (default ``jax.devices()``, every
    host's), or its first ``n_devices``."""
    devs = list(jax.devices() if devices is None else devices)
    if n_devices is not None:
        if not isinstance(n_devices, int) or not 1 <= n_devices <= len(devs):
            raise ValueError(f"n_devices: expected an int in [1, {len(devs)}], got {n_devices!r}")
        devs = devs[:n_devices]
    return Mesh(np.array(devs), (ENVS,))


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Split the leading axis over the mesh."""
    return NamedSharding(mesh, PartitionSpec(ENVS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def check_divisible(mesh: Mesh, name: str, batch: int) -> None:
    n = mesh.devices.size
    if batch % n:
        raise ValueError(
            f"{name}: the batch ({batch}) must be a multiple of the mesh's {n} devices "
            f"(pad it, e.g. with pad_batch)"
        )


def pad_batch(tree, multiple: int):
    """(tree padded along axis 0 to a multiple of ``multiple`` by repeating the last entry,
    the original batch size). Crop results with ``[:batch]``."""
    leaves = jax.tree.leaves(tree)
    b = int(np.shape(leaves[0])[0])
    extra = (-b) % multiple

    def pad(x):
        if extra == 0:
            return x
        x = jax.numpy.asarray(x)
        return jax.numpy.concatenate([x, jax.numpy.repeat(x[-1:], extra, axis=0)])

    return jax.tree.map(pad, tree), b


def shard_batch(mesh: Mesh, tree, name: str = "batch"):
    """Place every leaf of ``tree`` split along its leading axis over ``mesh``. On several
    processes each passes its local slice (the global batch is their concatenation)."""
    sh = batch_sharding(mesh)
    if jax.process_count() > 1:
        return jax.tree.map(lambda x: jax.make_array_from_process_local_data(sh, x), tree)
    for x in jax.tree.leaves(tree):
        check_divisible(mesh, name, int(np.shape(x)[0]))
    return jax.device_put(tree, sh)


def shard_envs(fn, mesh: Mesh, batched: tuple[bool, ...]):
    """``fn(*args)`` with the arguments marked True split along their leading axis over
    ``mesh`` and the others replicated; every output is split along its leading axis. The
    per-device body is ``fn`` itself on the local slice (``jax.shard_map``), jitted. The one
    implementation is the world package's (:func:`mjx_env.sharding.shard_envs`), which the
    simulation uses without importing ``dippest_jax``."""
    from mjx_env.sharding import shard_envs as _shard_envs

    return _shard_envs(fn, mesh, batched)
