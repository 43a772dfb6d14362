"""Analytic robot-obstacle contact (mjx_env.contact) against hand-computed distances and the
Go1's geoms posed by MuJoCo."""

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_env.contact import obstacle_sdf, robot_clearance, robot_spheres
from mjx_env.go1 import load_go1_model
from mjx_env.scene import BOX, CAPSULE, SPHERE, Scene


def scene_of(kinds, pos, size, active=None):
    k = len(kinds)
    z3 = jnp.zeros((k, 3))
    return Scene(
        kind=jnp.array(kinds),
        pos=jnp.array(pos, jnp.float32),
        size=jnp.array(size, jnp.float32),
        colour=z3,
        active=jnp.ones(k, bool) if active is None else jnp.array(active),
        floor_colour=jnp.zeros(3),
        pads=jnp.zeros((0, 4)),
        pad_colour=jnp.zeros((0, 3)),
        goal=jnp.zeros(2),
        start=jnp.zeros(3),
        vel=jnp.zeros((k, 2)),
    )


def test_obstacle_distances_by_hand():
    sc = scene_of(
        [BOX, SPHERE, CAPSULE, BOX],
        [[0, 0, 0], [0, 0, 0.5], [0, 0, 0.7], [0, 0, 0]],
        [[1, 1, 1], [0.5, 0, 0], [0.2, 0.5, 0], [1, 1, 1]],
        active=[True, True, True, False],
    )
    pts = jnp.array([[2.0, 0, 0], [0, 0, 2.0], [1.0, 0, 0.7], [0.5, 0, 0]])
    d = np.asarray(obstacle_sdf(sc, pts))
    assert d[0, 0] == pytest.approx(1.0) and d[1, 1] == pytest.approx(1.0)
    assert d[2, 2] == pytest.approx(0.8) and d[1, 2] == pytest.approx(2 - 1.2 - 0.2)
    assert d[3, 0] == pytest.approx(-0.5)  # inside the box: minus the depth to its nearest face
    assert np.isinf(d[:, 3]).all()
    assert d[0, 2] == pytest.approx(np.hypot(2.0, 0.2) - 0.2)  # below the capsule's segment


@pytest.fixture(scope="module")
def standing():
    m = load_go1_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    return m, d


def test_covering_spheres_lie_inside_their_geoms(standing):
    m, d = standing
    ids, offs, radii = robot_spheres(m)
    assert set(ids.tolist()) == set(range(1, m.ngeom))  # every geom but the floor
    for g, o, r in zip(ids, offs, radii, strict=True):
        size = m.geom_size[g]
        if m.geom_type[g] == 3:  # capsule: on the axis, the capsule's radius
            assert o[0] == o[1] == 0 and abs(o[2]) <= size[1] + 1e-6
            assert r == pytest.approx(size[0])
        elif m.geom_type[g] == 6:  # box: the sphere inside the box
            assert np.all(np.abs(o) + r <= size + 1e-6)


def test_go1_touches_an_obstacle_at_its_foot_and_not_one_ahead(standing):
    m, d = standing
    sph = robot_spheres(m)
    xpos, xmat = jnp.asarray(d.geom_xpos), jnp.asarray(d.geom_xmat).reshape(-1, 3, 3)
    foot = d.geom_xpos[m.geom("FR_foot").id]
    at_foot = scene_of([BOX], [[foot[0], foot[1], 0.05]], [[0.05, 0.05, 0.05]])
    ahead = scene_of([BOX], [[foot[0] + 1.0, foot[1], 0.05]], [[0.05, 0.05, 0.05]])
    over = scene_of(
        [SPHERE], [[d.geom_xpos[1][0], d.geom_xpos[1][1], d.geom_xpos[1][2] + 0.1]], [[0.05, 0, 0]]
    )
    assert float(robot_clearance(sph, xpos, xmat, at_foot)) < 0
    assert float(robot_clearance(sph, xpos, xmat, ahead)) > 0.7
    # a ball 0.1 m above the trunk's centre is 0.1 - 0.057 - 0.05 = -7 mm into the trunk
    assert float(robot_clearance(sph, xpos, xmat, over)) < 0
