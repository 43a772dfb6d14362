"""Waypoint selection, ROI statistics, local goal and path steps: hand-computed cases."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax.planning.selection import (
    SelectionConfig,
    horizon_bucket,
    path_steps,
    roi_mask,
    roi_stats,
    select_waypoint,
)

CFG = SelectionConfig()


def test_waypoint_median_distance_and_goal_direction():
    cur = jnp.array([50.0, 90.0])
    goal = jnp.array([50.0, 0.0])  # straight up
    # distances: 10, 30, 30, 30, 60 -> median 30; candidates 1, 2, 3 (band max(2, 4.5))
    wps = jnp.array([[50, 80], [80, 90], [50, 60], [20, 90], [50, 30]], jnp.float32)
    kept = jnp.ones(5, bool)
    wp = select_waypoint(CFG, cur, wps, kept, goal)
    assert int(wp.index) == 2 and bool(wp.ok)  # the one straight towards the goal
    # drop it: 1 and 3 tie on sim (both sideways, sim 0) -> equal |d - m| -> lower index
    wp = select_waypoint(CFG, cur, wps, kept.at[2].set(False), goal)
    # kept distances 10, 30, 30, 60 -> lower median 30
    assert int(wp.index) == 1
    wp = select_waypoint(CFG, cur, wps, jnp.zeros(5, bool), goal)
    assert not bool(wp.ok)


def test_roi_box_and_minimum_size():
    m = roi_mask(CFG, (40, 50), jnp.array([10.0, 30.0]), jnp.array([20.0, 10.0]))
    ys, xs = np.nonzero(np.asarray(m))
    # box x in [10 - 6, 20 + 6] = [4, 26], y in [10 - 6, 30 + 6] = [4, 36]
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (4, 26, 4, 36)
    tiny = roi_mask(
        SelectionConfig(roi_margin=0), (40, 50), jnp.array([5.0, 5.0]), jnp.array([5.0, 5.0])
    )
    assert int(tiny.sum()) == 9 * 9  # zero-area box grown to 2 * 4 + 1 px a side
    edge = roi_mask(CFG, (40, 50), jnp.array([0.0, 0.0]), jnp.array([0.0, 0.0]))
    assert int(edge.sum()) > 0


def test_roi_stats_hand_computed():
    # 10 x 10 frame: left half grey 200 (floor), right half grey 50 (obstacle)
    f = np.zeros((10, 10, 3), np.uint8)
    f[:, :5] = 200
    f[:, 5:] = 50
    mask = jnp.ones((10, 10), bool)
    wp = jnp.array([9.0, 0.0])
    st = roi_stats(CFG, jnp.asarray(f), mask, wp, prev_int=-1.0)
    # per channel: half 200, half 50 -> mean 125, std 75; px_var = 75 / 255
    np.testing.assert_allclose(np.asarray(st.px_std), [75, 75, 75], rtol=1e-5)
    assert float(st.px_var) == pytest.approx(75 / 255)
    # no prior: mode ties (50 pixels each) -> argmax takes the lower level, 50
    assert float(st.px_int) == 50.0
    # with the floor as prior (within tau = 30 of 190): 200, and the closest floor pixel to (9, 0)
    st = roi_stats(CFG, jnp.asarray(f), mask, wp, prev_int=190.0)
    assert float(st.px_int) == 200.0
    np.testing.assert_array_equal(np.asarray(st.goal), [4, 0])
    # a prior with nothing within tau falls back to the whole-ROI mode
    st = roi_stats(CFG, jnp.asarray(f), mask, wp, prev_int=120.0)
    assert float(st.px_int) == 50.0


def test_path_steps_and_buckets():
    # ps = 30 + 4 e^(10 * 0.1) = 30 + 4e = 40.873
    ps = path_steps(CFG, 30.0, 0.1)
    assert float(ps) == pytest.approx(30 + 4 * math.e, rel=1e-6)
    assert int(horizon_bucket(ps, (32, 64, 128))) == 64
    assert int(horizon_bucket(500.0, (32, 64, 128))) == 128
    assert int(horizon_bucket(3.0, (32, 64, 128))) == 32


def test_vmapped_equals_single():
    rng = np.random.default_rng(0)
    cur = jnp.asarray(rng.uniform(0, 60, (4, 2)), jnp.float32)
    wps = jnp.asarray(rng.uniform(0, 60, (4, 7, 2)), jnp.float32)
    kept = jnp.asarray(rng.random((4, 7)) > 0.3)
    goal = jnp.asarray(rng.uniform(0, 60, (4, 2)), jnp.float32)
    frames = jnp.asarray(rng.integers(0, 255, (4, 60, 60, 3)), jnp.uint8)

    def one(c, w, k, g, f):
        wp = select_waypoint(CFG, c, w, k, g)
        m = roi_mask(CFG, (60, 60), c, wp.point)
        return wp.index, roi_stats(CFG, f, m, wp.point, -1.0).goal

    bi, bg = jax.jit(jax.vmap(one))(cur, wps, kept, goal, frames)
    for e in range(4):
        i, g = one(cur[e], wps[e], kept[e], goal[e], frames[e])
        assert int(bi[e]) == int(i)
        np.testing.assert_array_equal(np.asarray(bg[e]), np.asarray(g))
