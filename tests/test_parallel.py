"""Sharded planning and environment rollouts (dippest_jax.parallel) on 4 CPU devices equal the
unsharded ones for the same keys. Runs in a subprocess: the device count is fixed when JAX
starts."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from dippest_jax import parallel

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import jax, numpy as np, pytest
from dippest_jax import model as M
from dippest_jax.parallel import env_mesh, shard_batch
from dippest_jax.planning.planner import Planner
from mjx_env.camera import d435i
from mjx_env.kinematic import EnvConfig, RolloutConfig, make_batched, make_rollout
from mjx_env.scene import make_scene_config

mesh = env_mesh()
assert mesh.devices.size == 4, mesh
cfg = M.tiny_config()
planner = Planner(cfg, M.init_params(cfg, jax.random.key(0)))
rng = np.random.default_rng(0)
b = 8
images = np.where(rng.uniform(size=(b, 100, 100, 1)) < 0.9, 255, 0).repeat(3, -1).astype(np.uint8)
starts = rng.uniform(5, 94, (b, 2)).astype(np.float32)
goals = rng.uniform(5, 94, (b, 2)).astype(np.float32)
kw = dict(steps=3, num_samples=2, horizon=16)
key = jax.random.key(7)
ref = planner.plan(images, starts, goals, key, **kw)
out = planner.plan(images, starts, goals, key, mesh=mesh, **kw)
assert len(out.paths.sharding.device_set) == 4
# pixels; per-device batches of 2 against one of 8 block the CPU's matmuls differently, and the
# untrained net's 3 steps amplify that rounding to ~1e-4 px (seen at 1.03e-4 once)
np.testing.assert_allclose(np.asarray(out.samples), np.asarray(ref.samples), atol=1e-3)
np.testing.assert_array_equal(np.asarray(out.valid), np.asarray(ref.valid))
with pytest.raises(ValueError, match=r"images: the batch \(6\) must be a multiple"):
    planner.plan(images[:6], starts[:6], goals[:6], key, mesh=mesh, **kw)

ecfg = EnvConfig(scene=make_scene_config("static_medium"), camera=d435i(24, 16))
keys = jax.random.split(jax.random.key(3), b)
reset0, step0, obs0 = make_batched(ecfg, render_chunk=2)
reset1, step1, obs1 = make_batched(ecfg, render_chunk=2, mesh=mesh)
s0, s1 = reset0(keys), reset1(shard_batch(mesh, keys))
twist = np.tile([[0.5, 0.0, 0.3]], (b, 1)).astype(np.float32)
s0, s1 = step0(s0, twist), step1(s1, twist)
np.testing.assert_allclose(np.asarray(s1.pose), np.asarray(s0.pose), atol=1e-6)
d0, d1 = obs0(s0)[1], obs1(s1)[1]
np.testing.assert_allclose(np.asarray(d1), np.asarray(d0), rtol=1e-5, atol=1e-5)
rc = RolloutConfig(n_steps=20)
r0, r1 = make_rollout(ecfg, rc)(s0), make_rollout(ecfg, rc, mesh=mesh)(s1)
assert len(r1.pose.sharding.device_set) == 4
np.testing.assert_allclose(np.asarray(r1.pose), np.asarray(r0.pose), atol=1e-5)
for f in ("collided", "reached", "path_length"):
    np.testing.assert_allclose(np.asarray(getattr(r1, f)), np.asarray(getattr(r0, f)), atol=1e-5)
assert float(np.asarray(r0.path_length).max()) > 0.1  # the robots moved
# chunk after chunk on the mesh (1 + 1 environments a device): the same rollouts
r2 = make_rollout(ecfg, rc, mesh, env_chunk=1)(s1)
np.testing.assert_allclose(np.asarray(r2.pose), np.asarray(r0.pose), atol=1e-5)

# the closed loop with DiPPeST in it (dippest_jax.sim.planned), tiny planner, one environment a
# device
from dippest_jax.planning.dippest import DiPPeSTConfig
from dippest_jax.planning.lk import LKConfig
from dippest_jax.sim.planned import PlannedConfig, make_planned_rollout

pcam = EnvConfig(scene=make_scene_config("static_medium"), camera=d435i(32, 24))
dcfg = DiPPeSTConfig(model=cfg, lk=LKConfig(win_size=7, max_level=1), n_waypoints=4,
                     horizon_buckets=(16,), global_horizon=16, steps=2, replans=1,
                     frame_hw=(24, 32))
pc = PlannedConfig(planner=dcfg, n_frames=2, steps_per_frame=2)
e0 = reset0(keys[:4])
pk = jax.random.split(jax.random.key(5), 4)
f0, l0 = make_planned_rollout(pcam, pc)(planner.params, e0, pk)
f1, l1 = make_planned_rollout(pcam, pc, mesh=mesh)(planner.params, shard_batch(mesh, e0),
                                                   shard_batch(mesh, pk))
assert len(f1.env.pose.sharding.device_set) == 4
np.testing.assert_array_equal(np.asarray(l1.valid), np.asarray(l0.valid))
np.testing.assert_allclose(np.asarray(l1.path_xy), np.asarray(l0.path_xy), atol=1e-3)
np.testing.assert_allclose(np.asarray(f1.env.pose), np.asarray(f0.env.pose), atol=1e-3)
print("PARALLEL OK")
"""


def test_sharded_planning_and_rollouts_equal_unsharded_on_four_cpu_devices():
    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
        "JAX_PLATFORMS": "cpu",
        "PYTHONPATH": str(ROOT),
    }
    r = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=900
    )
    assert r.returncode == 0 and "PARALLEL OK" in r.stdout, r.stdout[-3000:] + r.stderr[-3000:]


def test_mesh_and_padding_helpers():
    mesh = parallel.env_mesh()
    assert mesh.axis_names == ("envs",) and mesh.devices.size == len(jax.devices())
    with pytest.raises(ValueError, match="n_devices: expected an int"):
        parallel.env_mesh(n_devices=len(jax.devices()) + 1)
    tree = {"a": np.arange(5), "b": np.ones((5, 2))}
    padded, b = parallel.pad_batch(tree, 4)
    assert b == 5 and padded["a"].shape == (8,) and padded["b"].shape == (8, 2)
    assert np.asarray(padded["a"])[-1] == 4
    assert not parallel.initialize_distributed()  # one process, nothing configured
    with pytest.raises(ValueError, match="initialize_distributed: expected"):
        parallel.initialize_distributed(coordinator_address="localhost:1234")
