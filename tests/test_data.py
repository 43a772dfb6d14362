"""Map generator, exact shortest paths (checked against networkx), label-exact augmentation."""

import math

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest

from dippest_jax.planning.validity import free_fraction
from dippest_jax.training.data import FAMILIES, augment, make_map, make_problems


def networkx_cost(free, start, goal):
    """Dijkstra on an 8-connected grid graph without corner cutting, built independently."""
    h, w = free.shape
    g = nx.Graph()
    for y in range(h):
        for x in range(w):
            if not free[y, x]:
                continue
            for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
                yy, xx = y + dy, x + dx
                if not (0 <= yy < h and 0 <= xx < w and free[yy, xx]):
                    continue
                if dy and dx and not (free[y + dy, x] and free[y, x + dx]):
                    continue
                g.add_edge((x, y), (xx, yy), weight=math.sqrt(2) if dy and dx else 1.0)
    return nx.dijkstra_path_length(g, tuple(start), tuple(goal))


@pytest.fixture(scope="module")
def problems():
    return make_problems(3, 40, chunk=40)


def test_reproducible_from_seed():
    a = make_problems(11, 6, chunk=8)
    b = make_problems(11, 6, chunk=8)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    c = make_problems(12, 6, chunk=8)
    assert not np.array_equal(a["free"], c["free"])


def test_every_family_generates_distinct_structure():
    rng = np.random.default_rng(0)
    fracs = {f: np.mean([make_map(f, rng).mean() for _ in range(5)]) for f in FAMILIES}
    assert all(0.3 < v < 0.95 for v in fracs.values()), fracs
    with pytest.raises(ValueError, match="family"):
        make_map("spiral", rng)


def test_costs_are_optimal_against_networkx(problems):
    for i in range(12):
        start = problems["start"][i].astype(int)
        goal = problems["goal"][i].astype(int)
        ref = networkx_cost(problems["free"][i], start, goal)
        assert problems["length"][i] == pytest.approx(ref, rel=1e-5)


def test_paths_are_collision_free_and_connect_endpoints(problems):
    for i in range(len(problems["free"])):
        n = problems["n_points"][i]
        path = problems["path"][i]
        np.testing.assert_allclose(path[0], problems["start"][i])
        np.testing.assert_allclose(path[n - 1], problems["goal"][i], atol=1e-4)
        np.testing.assert_allclose(
            path[n:], np.broadcast_to(path[n - 1], path[n:].shape), atol=1e-4
        )
        assert float(free_fraction(jnp.asarray(problems["free"][i]), jnp.asarray(path))) == 1.0
        seg = np.linalg.norm(np.diff(path[:n], axis=0), axis=-1)
        assert seg.max() <= 1.0 + 1e-4  # <= 1 px spacing
        # resampling only cuts corners: never longer than the optimal cost, at most ~3% shorter
        assert 0.97 * problems["length"][i] - 1 <= seg.sum() <= problems["length"][i] + 1e-3
        assert np.hypot(*(problems["goal"][i] - problems["start"][i])) >= 20.0


def test_augmentation_keeps_labels_exact(problems):
    free = jnp.asarray(problems["free"][0])
    s, g, p = (jnp.asarray(problems[k][0]) for k in ("start", "goal", "path"))
    seen = set()
    for k in range(8):
        f2, s2, g2, p2 = augment(free, s, g, p, k)
        # every point lands on a free pixel of the transformed map, as before the transform
        pts = np.round(np.asarray(jnp.concatenate([s2[None], g2[None], p2]))).astype(int)
        assert np.asarray(f2)[pts[:, 1], pts[:, 0]].all()
        assert float(free_fraction(f2, p2)) == 1.0
        seen.add(np.asarray(f2).tobytes())
    assert len(seen) == 8  # eight different maps
    f1, s1, *_ = augment(free, s, g, p, 2)  # one quarter turn: (x, y) -> (y, 99 - x)
    np.testing.assert_allclose(np.asarray(s1), [float(s[1]), 99.0 - float(s[0])])
    np.testing.assert_array_equal(np.asarray(f1), np.rot90(problems["free"][0]))


def test_augment_vmaps_with_traced_symmetry(problems):
    b = 4
    args = [jnp.asarray(problems[k][:b]) for k in ("free", "start", "goal", "path")]
    ks = jnp.arange(b)
    out = jax.vmap(augment)(*args, ks)
    for i in range(b):
        one = augment(*(a[i] for a in args), int(ks[i]))
        for u, v in zip(out, one, strict=True):
            np.testing.assert_array_equal(np.asarray(u[i]), np.asarray(v))
