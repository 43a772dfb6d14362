"""DiPPeST local planner mechanics with a tiny random DiPPeR (no trained weights needed)."""

import dataclasses
import functools

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax import model as M
from dippest_jax.diffusion.guidance import GuidanceConfig
from dippest_jax.exec import ExecConfig
from dippest_jax.planning.dippest import (
    DiPPeSTConfig,
    init,
    make_batched,
    step,
)
from dippest_jax.planning.lk import LKConfig
from dippest_jax.planning.selection import horizon_bucket
from tests.helpers import TINY_NET

H, W = 48, 64


@functools.cache
def single(cfg):
    """One environment's ``init`` and ``step``, jitted once per config: called eagerly, every
    call would trace and compile the bucket switch again."""
    return jax.jit(functools.partial(init, cfg)), jax.jit(functools.partial(step, cfg))


def scene(shift=0.0, seed=0):
    """A textured floor (grey ~170) with a dark box; the camera moves ``shift`` px forwards."""
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur((rng.random((H + 20, W)) * 60 + 140).astype(np.float32), (0, 0), 1.5)
    img = tex.copy()
    cv2.rectangle(img, (26, 20), (38, 30), 30.0, -1)
    m = np.float32([[1, 0, 0], [0, 1, shift - 10]])
    out = cv2.warpAffine(img, m, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT101)
    return np.repeat(np.clip(out, 0, 255).astype(np.uint8)[..., None], 3, axis=-1)


@pytest.fixture(scope="module")
def setup(tiny):
    mcfg, params = tiny
    cfg = DiPPeSTConfig(
        model=mcfg,
        lk=LKConfig(win_size=11, max_level=2),
        n_waypoints=8,
        horizon_buckets=(16, 32),
        global_horizon=32,
        steps=2,
        replans=2,
        frame_hw=(H, W),
    )
    return cfg, params


def test_init_and_step_shapes_and_semantics(setup):
    cfg, params = setup
    f0 = scene()
    init1, step1 = single(cfg)
    st = init1(
        params, jnp.asarray(f0), jnp.array([31.5, 47.0]), jnp.array([32.0, 2.0]), jax.random.key(0)
    )
    assert st.waypoints.shape == (8, 2) and st.last_path.shape == (cfg.t_max, 2)
    st2, plan = step1(params, st, jnp.asarray(scene(2.0)))
    assert plan.path.shape == (cfg.t_max, 2)
    assert int(plan.horizon) in cfg.horizon_buckets
    assert 0 <= int(plan.n_replans) <= cfg.replans + 1
    assert bool(plan.valid) == (int(plan.n_replans) <= cfg.replans)
    if not bool(plan.valid):  # "keep": the previous valid path comes back, moved with the image
        kept = np.asarray(st2.kept)
        flow = np.median(np.asarray(st2.waypoints - st.waypoints)[kept], 0) if kept.any() else 0
        np.testing.assert_allclose(
            np.asarray(plan.path), np.asarray(st.last_path) + flow, atol=1e-4
        )
    # the local goal lies inside the frame and ps follows eq. (7) with the bucket above it
    assert 0 <= float(plan.goal[0]) < W and 0 <= float(plan.goal[1]) < H
    assert int(plan.horizon) == int(horizon_bucket(plan.ps, cfg.horizon_buckets))
    # the camera moved 2 px forwards: kept waypoints move ~2 px down the frame
    moved = np.asarray(st2.waypoints - st.waypoints)[np.asarray(st2.kept)]
    if len(moved):
        assert np.median(moved[:, 1]) == pytest.approx(2.0, abs=0.5)


def test_init_and_step_may_use_two_checkpoints(setup, one_level):
    """The state holds no network: a global plan from one checkpoint, local plans from another
    (here a one-level U-Net). The network enters only sampling, so tracking, selection, the
    local goal and eq. (7) come out the same with either."""
    cfg, params = setup
    mcfg_b, params_b = one_level
    cfg_b = dataclasses.replace(cfg, model=mcfg_b)
    init1, step1 = single(cfg)
    st = init1(
        params,
        jnp.asarray(scene()),
        jnp.array([31.5, 47.0]),
        jnp.array([32.0, 2.0]),
        jax.random.key(0),
    )
    f1 = jnp.asarray(scene(2.0))
    st_a, pa = step1(params, st, f1)
    st_b, pb = single(cfg_b)[1](params_b, st, f1)
    for name in ("goal", "ps", "horizon", "waypoint"):
        np.testing.assert_allclose(np.asarray(getattr(pb, name)), np.asarray(getattr(pa, name)))
    np.testing.assert_allclose(np.asarray(st_b.waypoints), np.asarray(st_a.waypoints))
    assert pb.path.shape == pa.path.shape == (cfg.t_max, 2)
    assert np.isfinite(np.asarray(pb.path)).all()
    assert 0 <= int(pb.n_replans) <= cfg.replans + 1


def test_step_with_local_map_features(setup):
    """A model with local map features (``LocalConfig``) and the floor-relative image input
    (``image_input="floor"``, the 100x100 design) plans the local path: the frame is encoded
    with the frame's start and local goal, and everything before sampling is the same as with
    the paper's network."""
    cfg, params = setup
    mcfg = M.make_config(
        **TINY_NET,
        local=dict(channels=16),
        layout=M.LayoutConfig(image_input="floor"),
    )
    cfg_l = dataclasses.replace(cfg, model=mcfg)
    params_l = M.init_params(mcfg, jax.random.key(4))
    init1, step1 = single(cfg)
    st = init1(
        params,
        jnp.asarray(scene()),
        jnp.array([31.5, 47.0]),
        jnp.array([32.0, 2.0]),
        jax.random.key(0),
    )
    f1 = jnp.asarray(scene(2.0))
    _, pa = step1(params, st, f1)
    _, pl = single(cfg_l)[1](params_l, st, f1)
    for name in ("goal", "ps", "horizon", "waypoint"):
        np.testing.assert_allclose(np.asarray(getattr(pl, name)), np.asarray(getattr(pa, name)))
    assert pl.path.shape == (cfg.t_max, 2) and np.isfinite(np.asarray(pl.path)).all()
    assert 0 <= int(pl.n_replans) <= cfg.replans + 1


@pytest.mark.parametrize("guided", [pytest.param(False, marks=pytest.mark.slow), True])
def test_batched_equals_single_environment(setup, guided):
    cfg, params = setup
    if guided:  # obstacle-cost guidance on the validity mask: per environment, so still equal
        # (one bucket: the buckets' vmapped dispatch is the unguided case's; half the compiling)
        g = GuidanceConfig(scale=30.0)
        cfg = dataclasses.replace(cfg, guidance=g, horizon_buckets=(32,))
    frames0 = np.stack([scene(0, s) for s in range(3)])
    frames1 = np.stack([scene(1.5, s) for s in range(3)])
    starts = jnp.tile(jnp.array([31.5, 47.0]), (3, 1))
    goals = jnp.array([[32.0, 2.0], [10.0, 5.0], [55.0, 4.0]])
    keys = jax.random.split(jax.random.key(1), 3)
    init_b, step_b = make_batched(cfg)
    sb = init_b(params, jnp.asarray(frames0), starts, goals, keys)
    sb2, pb = step_b(params, sb, jnp.asarray(frames1))
    init1, step1 = single(cfg)
    for e in range(3):
        s = init1(params, jnp.asarray(frames0[e]), starts[e], goals[e], keys[e])
        s2, p = step1(params, s, jnp.asarray(frames1[e]))
        np.testing.assert_allclose(np.asarray(pb.path[e]), np.asarray(p.path), atol=1e-3)
        assert int(pb.horizon[e]) == int(p.horizon)
        assert bool(pb.valid[e]) == bool(p.valid)
        np.testing.assert_allclose(
            np.asarray(sb2.waypoints[e]), np.asarray(s2.waypoints), atol=1e-3
        )


def test_grouped_buckets_equal_every_bucket(setup):
    """The batched step's sorted groups (``ExecConfig.bucket_group``; two groups of two here,
    the last padded) give each environment what the vmap of the one-environment step gives,
    on a batch whose environments need different buckets."""
    cfg, params = setup
    cfg = dataclasses.replace(cfg, horizon_buckets=(48, 64))
    frames0 = np.stack([scene(0, s) for s in range(3)])
    frames1 = np.stack([scene(1.5, s) for s in range(3)])
    starts = jnp.tile(jnp.array([31.5, 47.0]), (3, 1))
    goals = jnp.array([[32.0, 40.0], [10.0, 5.0], [55.0, 4.0]])  # a near and two far goals
    keys = jax.random.split(jax.random.key(1), 3)
    out = {}
    for group in (None, 2):
        c = dataclasses.replace(cfg, exec=cfg.exec.replace(bucket_group=group))
        init_b, step_b = make_batched(c)
        sb = init_b(params, jnp.asarray(frames0), starts, goals, keys)
        out[group] = step_b(params, sb, jnp.asarray(frames1))
    (s_a, p_a), (s_b, p_b) = out[None], out[2]
    assert len(set(np.asarray(p_a.horizon).tolist())) == 2  # the batch needs both buckets
    np.testing.assert_array_equal(np.asarray(p_a.horizon), np.asarray(p_b.horizon))
    np.testing.assert_array_equal(np.asarray(p_a.valid), np.asarray(p_b.valid))
    np.testing.assert_array_equal(np.asarray(p_a.n_replans), np.asarray(p_b.n_replans))
    np.testing.assert_allclose(np.asarray(p_a.path), np.asarray(p_b.path), atol=1e-3)
    np.testing.assert_allclose(np.asarray(s_a.last_path), np.asarray(s_b.last_path), atol=1e-3)


@pytest.mark.slow  # batched steps against single ones: test_grouped_buckets_equal_every_bucket
def test_batch_horizon_max_equals_single_with_that_bucket(setup):

    cfg, params = setup
    # buckets that split this batch's ps values (about 43, 54 and 81)
    cfg = dataclasses.replace(cfg, horizon_buckets=(48, 64))
    cfg_max = dataclasses.replace(cfg, batch_horizon="max")
    frames0 = np.stack([scene(0, s) for s in range(3)])
    frames1 = np.stack([scene(1.5, s) for s in range(3)])
    starts = jnp.tile(jnp.array([31.5, 47.0]), (3, 1))
    goals = jnp.array([[32.0, 40.0], [10.0, 5.0], [55.0, 4.0]])  # a near and two far goals
    keys = jax.random.split(jax.random.key(1), 3)
    init_b, step_b = make_batched(cfg_max)
    sb = init_b(params, jnp.asarray(frames0), starts, goals, keys)
    sb2, pb = step_b(params, sb, jnp.asarray(frames1))
    h = int(pb.horizon[0])
    assert (np.asarray(pb.horizon) == h).all() and h in cfg.horizon_buckets
    own = [int(horizon_bucket(p, cfg.horizon_buckets)) for p in np.asarray(pb.ps)]
    assert max(own) == h and min(own) < h  # one environment plans above its own bucket
    step1 = single(dataclasses.replace(cfg, horizon_buckets=(h,)))[1]
    for e in range(3):
        s = jax.tree.map(lambda a, e=e: a[e], sb)
        s2, p = step1(params, s, jnp.asarray(frames1[e]))
        np.testing.assert_allclose(np.asarray(pb.path[e]), np.asarray(p.path), atol=1e-3)
        assert bool(pb.valid[e]) == bool(p.valid)
        np.testing.assert_allclose(
            np.asarray(sb2.last_path[e]), np.asarray(s2.last_path), atol=1e-3
        )
    with pytest.raises(ValueError, match="batch_horizon"):
        DiPPeSTConfig(model=cfg.model, batch_horizon="min")


@pytest.mark.slow  # the sampler's (test_sampler.py) and tracker's (test_lk.py) choices in a step
def test_execution_choices_give_the_same_plan(setup):
    """The Pallas tracker (its interpreter here) and the encoder's GEMM convolutions change how
    a frame is computed, not the plan."""
    cfg, params = setup
    fast = dataclasses.replace(cfg, exec=cfg.exec.replace(tracker="pallas", encoder_conv="matmul"))
    args = (jnp.asarray(scene()), jnp.array([31.5, 47.0]), jnp.array([32.0, 2.0]))
    st = jax.jit(lambda *a: init(cfg, params, *a))(*args, jax.random.key(0))  # the same state
    runs = []
    for c in (cfg, fast):
        runs.append(jax.jit(lambda s, f, c=c: step(c, params, s, f))(st, jnp.asarray(scene(2.0))))
    (s_ref, p_ref), (s_fast, p_fast) = runs
    np.testing.assert_array_equal(np.asarray(s_fast.kept), np.asarray(s_ref.kept))
    np.testing.assert_allclose(np.asarray(s_fast.waypoints), np.asarray(s_ref.waypoints), atol=1e-3)
    assert int(p_fast.horizon) == int(p_ref.horizon) and bool(p_fast.valid) == bool(p_ref.valid)
    np.testing.assert_allclose(np.asarray(p_fast.path), np.asarray(p_ref.path), atol=1e-2)
    with pytest.raises(ValueError, match="exec.encoder_conv"):
        ExecConfig(encoder_conv="cudnn")
    with pytest.raises(TypeError, match="exec"):
        DiPPeSTConfig(model=cfg.model, exec="xla")
    # "auto": GEMM convolutions for one environment on a GPU, cuDNN's for batches and elsewhere
    enc = lambda n, backend, ex=None: (ex or ExecConfig()).resolve(None, n, False, backend)
    enc_conv = lambda *a: enc(*a).encoder_conv
    assert enc_conv(1, "gpu") == "matmul" and enc_conv(2, "gpu") == "xla"
    assert enc_conv(1, "cpu") == "xla"
    assert enc_conv(64, "gpu", ExecConfig(encoder_conv="matmul")) == "matmul"


def test_bad_input(setup):
    cfg, params = setup
    f0 = jnp.asarray(scene())
    with pytest.raises(ValueError, match="frame: expected"):
        init(cfg, params, f0[:10], jnp.array([1.0, 1.0]), jnp.array([2.0, 2.0]), jax.random.key(0))
    with pytest.raises(ValueError, match="goal_px: must lie inside the 64x48 frame"):
        init(cfg, params, f0, jnp.array([1.0, 1.0]), jnp.array([99.0, 2.0]), jax.random.key(0))
    with pytest.raises(ValueError, match="fallback"):
        DiPPeSTConfig(model=cfg.model, fallback="panic")


def test_cli_local_writes_video(tiny, one_level, tmp_path):
    from dippest_jax.cli import main
    from dippest_jax.io import checkpoint

    cfg, params = tiny
    checkpoint.save(tmp_path / "ck", cfg, params, metadata={"train_config": {"buckets": [16, 32]}})
    # the global plan from a one-level U-Net, the local plans from the tiny two-level one
    checkpoint.save(tmp_path / "g", *one_level)
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(3):
        cv2.imwrite(str(frames / f"{i:02d}.png"), scene(i * 1.0))
    out = tmp_path / "local.mp4"
    rc = main(
        [
            "local",
            str(frames),
            "--start",
            "31.5,47",
            "--goal",
            "32,2",
            "--out",
            str(out),
            "--checkpoint",
            str(tmp_path / "ck"),
            "--global-checkpoint",
            str(tmp_path / "g"),
            "--steps",
            "2",
            "--guidance",
            "30",
        ]
    )
    assert rc == 0
    cap = cv2.VideoCapture(str(out))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 2  # one overlay frame per local plan
    cv2.imwrite(str(frames / "99.png"), np.zeros((10, 10, 3), np.uint8))
    assert (
        main(
            [
                "local",
                str(frames),
                "--start",
                "1,1",
                "--goal",
                "2,2",
                "--checkpoint",
                str(tmp_path / "ck"),
            ]
        )
        == 2
    )


@pytest.mark.slow  # the sampler's warm start: test_solvers.py; here in a step
def test_warm_started_replanning(setup):
    """``warm_steps``: each frame starts from the previous plan moved with the image and runs
    only the last steps; warm_steps = steps is the cold start (the same plan); fewer steps give
    a plan from the current start, pinned at both ends like the cold one."""
    cfg, params = setup
    cfg = dataclasses.replace(cfg, steps=4)
    args = (jnp.asarray(scene()), jnp.array([31.5, 47.0]), jnp.array([32.0, 2.0]))
    st = jax.jit(lambda *a: init(cfg, params, *a))(*args, jax.random.key(0))
    frame = jnp.asarray(scene(2.0))
    plans = {}
    for w in (None, 4, 2):
        c = dataclasses.replace(cfg, warm_steps=w)
        plans[w] = jax.jit(lambda s, f, c=c: step(c, params, s, f))(st, frame)[1]
    np.testing.assert_array_equal(np.asarray(plans[4].path), np.asarray(plans[None].path))
    assert int(plans[2].horizon) == int(plans[None].horizon)
    assert np.isfinite(np.asarray(plans[2].path)).all()
    # the candidates themselves: pinned at the start and the local goal, not the cold ones
    from dippest_jax.planning.dippest import _candidates, _encode

    start, goal = jnp.asarray(cfg.current), jnp.array([30.0, 10.0])
    enc = jax.jit(lambda *a: _encode(cfg, params, *a))(frame, start, goal)  # (eager: op by op)
    allowed = jnp.ones((H, W), bool)
    prev = st.last_path
    cand = lambda w: np.asarray(
        jax.jit(
            lambda e, s, g, k, a, p: _candidates(
                dataclasses.replace(cfg, warm_steps=w), params, e, s, g, k, 16, a, p
            )
        )(enc, start, goal, jax.random.key(3), allowed, prev)
    )
    cold, warm = cand(None), cand(2)
    assert warm.shape == cold.shape == (cfg.replans + 1, 16, 2)
    np.testing.assert_allclose(warm[:, 0], np.broadcast_to(start, (3, 2)), atol=1e-3)
    np.testing.assert_allclose(warm[:, -1], np.broadcast_to(goal, (3, 2)), atol=1e-3)
    assert not np.allclose(warm, cold)
    # the warm path: the previous plan resampled and bent onto the new endpoints
    from dippest_jax.planning.dippest import _warm_path

    prev = jnp.stack([jnp.linspace(0, 10, 7), jnp.zeros(7)], -1)
    wp = np.asarray(_warm_path(prev, jnp.array([1.0, 1.0]), jnp.array([12.0, -1.0]), 5))
    np.testing.assert_allclose(wp[0], [1, 1], atol=1e-6)
    np.testing.assert_allclose(wp[-1], [12, -1], atol=1e-6)
    np.testing.assert_allclose(np.diff(wp[:, 0]), 2.75, atol=1e-5)  # evenly spaced
