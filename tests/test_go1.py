"""The Go1 model compiles, has the published masses and limits, stands, and runs in MJX."""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_env.go1 import STAND_JOINTS, load_go1_model


@pytest.fixture(scope="module")
def model():
    return load_go1_model()


def test_model_figures(model):
    assert model.nq == 7 + 12 and model.nu == 12
    # 5.204 trunk + 4 x (0.680 hip + 1.009 thigh + 0.196 calf) = 12.744 kg
    assert model.body_subtreemass[1] == pytest.approx(12.744, abs=1e-3)
    calf = model.joint("FR_calf")
    np.testing.assert_allclose(model.jnt_range[calf.id], [-2.818, -0.888])
    np.testing.assert_allclose(model.jnt_actfrcrange[calf.id], [-35.55, 35.55])
    np.testing.assert_allclose(model.jnt_actfrcrange[model.joint("FL_hip").id], [-23.7, 23.7])


def test_stands_for_two_seconds(model):
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    np.testing.assert_allclose(d.ctrl, STAND_JOINTS)
    for _ in range(int(2.0 / model.opt.timestep)):
        mujoco.mj_step(model, d)
    qw, qx, qy, _ = d.qpos[3:7]
    up = 1 - 2 * (qx * qx + qy * qy)  # world-z component of the trunk's z axis
    assert 0.22 < d.qpos[2] < 0.32 and up > 0.99
    feet = {model.geom(f"{leg}_foot").id for leg in ("FR", "FL", "RR", "RL")}
    touching = {int(g) for c in d.contact[: d.ncon] for g in (c.geom1, c.geom2)}
    assert feet <= touching  # all four feet on the floor, nothing else
    assert touching - feet == {model.geom("floor").id}


def test_mjx_matches_mujoco(model):
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    mx, dx = mjx.put_model(model), mjx.put_data(model, d)
    dx = jax.jit(lambda x: jax.lax.fori_loop(0, 25, lambda i, y: mjx.step(mx, y), x))(dx)
    for _ in range(25):
        mujoco.mj_step(model, d)
    np.testing.assert_allclose(np.asarray(dx.qpos), d.qpos, atol=1e-4)
