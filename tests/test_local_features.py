"""Per-waypoint local map features (``LocalConfig``): the gather, the sampler, checkpoints,
gradients, clearance-aware data and the compact training state."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax import model as M
from dippest_jax.diffusion.sampler import SamplerConfig, make_sample_fn
from dippest_jax.io import checkpoint
from dippest_jax.training.data import make_problems
from dippest_jax.training.data.dataset import FIELD_NONE, clearance_weight, field_values
from tests.helpers import TINY_NET, random_problem


def _cfg(**local):
    return M.make_config(
        **TINY_NET,
        local={"channels": 16, **local},
    )


@pytest.fixture(scope="module")
def local_model():
    cfg = _cfg()
    return cfg, M.init_params(cfg, jax.random.key(5))


def _bilinear_reference(fmap, cells):
    """NumPy bilinear interpolation with border clamping, one point at a time."""
    h, w, _ = fmap.shape
    out = []
    for x, y in cells:
        x, y = min(max(x, 0.0), w - 1.0), min(max(y, 0.0), h - 1.0)
        x0, y0 = min(int(np.floor(x)), w - 2), min(int(np.floor(y)), h - 2)
        fx, fy = x - x0, y - y0
        v = (
            fmap[y0, x0] * (1 - fx) * (1 - fy)
            + fmap[y0, x0 + 1] * fx * (1 - fy)
            + fmap[y0 + 1, x0] * (1 - fx) * fy
            + fmap[y0 + 1, x0 + 1] * fx * fy
        )
        out.append(v)
    return np.stack(out)


def test_sampled_features_equal_bilinear_interpolation(local_model, rng):
    cfg, params = local_model
    img, s, g, x, _ = random_problem(rng, 2, t=16)
    x = x * 1.3  # some waypoints off the map: clamped to the border
    _, local_map = M.encode_problem(cfg, params, jnp.asarray(img), s, g)
    assert local_map.shape == (2, 50, 50, 16)
    got = np.asarray(M.local_features(cfg, local_map, jnp.asarray(x)))
    px = np.asarray(M.net_to_pixels(cfg, x))
    cells = (px + 0.5) * 0.5 - 0.5  # pixel centres on the stride-2 map
    for b in range(2):
        want = _bilinear_reference(np.asarray(local_map[b], np.float64), cells[b])
        np.testing.assert_allclose(got[b], want, rtol=1e-5, atol=1e-5)
    # a waypoint on a cell centre reads that cell exactly
    centre = M.pixels_to_net(cfg, jnp.array([[[2 * 7 + 0.5, 2 * 3 + 0.5]]]))
    np.testing.assert_allclose(
        M.local_features(cfg, local_map[:1], centre)[0, 0], local_map[0, 3, 7], atol=1e-5
    )


def test_endpoints_reach_the_encoder(local_model, rng):
    cfg, params = local_model
    img, s, g, _, _ = random_problem(rng, 1)
    _, a = M.encode_problem(cfg, params, jnp.asarray(img), s, g)
    _, b = M.encode_problem(cfg, params, jnp.asarray(img), s, -g)
    assert float(jnp.max(jnp.abs(a - b))) > 1e-4
    heat = M.endpoint_heatmaps(cfg, jnp.asarray(s), jnp.asarray(g))
    px = np.round(np.asarray(M.net_to_pixels(cfg, g))[0]).astype(int)
    assert heat.shape == (1, 100, 100, 2)
    assert float(heat[0, px[1], px[0], 1]) > 0.85


def test_batched_equals_single(local_model, rng):
    cfg, params = local_model
    img, s, g, _, _ = random_problem(rng, 3)
    img, s, g = jnp.asarray(img), jnp.asarray(s), jnp.asarray(g)
    keys = jax.random.split(jax.random.key(2), 3)
    fn = make_sample_fn(cfg, SamplerConfig("ddim", steps=3, horizon=16, num_samples=2))
    batched = np.asarray(fn(params, img, s, g, keys))
    for i in range(3):
        one = np.asarray(fn(params, img[i : i + 1], s[i : i + 1], g[i : i + 1], keys[i : i + 1]))
        np.testing.assert_allclose(batched[i], one[0], rtol=1e-5, atol=1e-5)


def test_round_trip_through_save_and_load(local_model, tmp_path, rng):
    cfg, params = local_model
    checkpoint.save(tmp_path / "m", cfg, params)
    cfg2, params2 = checkpoint.load(tmp_path / "m")
    assert cfg2 == cfg and cfg2.local == cfg.local and cfg2.unet.local_dim == 16
    img, s, g, x, k = random_problem(rng, 2)
    a = M.predict_noise(cfg, params, img, s, g, x, k)
    b = M.predict_noise(cfg2, params2, img, s, g, x, k)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_rescaled_checkpoint_runs_the_same_weights_on_larger_images(tmp_path, rng):
    """checkpoint.rescale: a propagating network saved at 32 px runs at 64 px with twice the
    sweeps and new horizon buckets; the weights and the rest of the metadata are the source's;
    the planner plans finite paths with it; a bad request names its argument."""
    from dippest_jax.planning.planner import load_planner

    lay = M.LayoutConfig(image_size=(32, 32))
    cfg = M.make_config(**TINY_NET, local={"channels": 16, "propagate": 8}, layout=lay)
    params = M.init_params(cfg, jax.random.key(2))
    meta = {"steps": 9, "schedule": {"horizon_buckets": [16]}, "guidance": {"scale": 5.0}}
    checkpoint.save(tmp_path / "src", cfg, params, "float16", metadata=meta)
    new, out = checkpoint.rescale(tmp_path / "src", tmp_path / "big", 64, 16, buckets=[16, 32])
    assert new.layout.image_size == (64, 64) and new.local.propagate == 16
    assert new.replace(layout=cfg.layout, local=cfg.local) == cfg
    cfg2, params2 = checkpoint.load(out)
    assert cfg2 == new
    src_params = checkpoint.load(tmp_path / "src")[1]
    for a, b in zip(jax.tree.leaves(src_params), jax.tree.leaves(params2), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    side = checkpoint.load_config(out)[1]
    assert side["weights_dtype"] == "float16"
    m = side["metadata"]
    assert m["steps"] == 9 and m["guidance"] == {"scale": 5.0}
    assert m["schedule"]["horizon_buckets"] == [16, 32]
    assert m["rescaled_from"]["image_size"] == [32, 32] and m["rescaled_from"]["propagate"] == 8
    planner = load_planner(out, guidance=0.0)
    assert planner.cfg.layout.image_size == (64, 64)
    img = rng.integers(0, 256, (1, 64, 64, 3)).astype(np.uint8)
    res = planner.plan(img, np.float32([[5, 5]]), np.float32([[58, 58]]), jax.random.key(0))
    assert np.isfinite(np.asarray(res.paths)).all()
    with pytest.raises(ValueError, match="image_size"):
        checkpoint.rescale(tmp_path / "src", tmp_path / "x", 8)
    with pytest.raises(ValueError, match="buckets"):
        checkpoint.rescale(tmp_path / "src", tmp_path / "x", 64, buckets=[4])
    plain = _cfg()
    checkpoint.save(tmp_path / "plain", plain, M.init_params(plain, jax.random.key(0)))
    with pytest.raises(ValueError, match="propagate"):
        checkpoint.rescale(tmp_path / "plain", tmp_path / "x", 64, 16)
    paper = M.make_config(**TINY_NET)
    checkpoint.save(tmp_path / "paper", paper, M.init_params(paper, jax.random.key(0)))
    with pytest.raises(ValueError, match="source"):
        checkpoint.rescale(tmp_path / "paper", tmp_path / "x", 64)


def test_gradients_reach_the_encoder_through_the_gather(rng):
    # no global image feature in the conditioning: the only path from the encoder to the
    # noise prediction is the local map sampled at the waypoints
    cfg = _cfg(fields=False)
    cfg = cfg.replace(
        layout=cfg.layout.__class__(cond_order=("start", "goal", "image")),
    )
    params = M.init_params(cfg, jax.random.key(1))
    img, s, g, x, k = random_problem(rng, 2)

    def loss(enc, via_gather: bool):
        p = {**params, "encoder": enc}
        cond, local_map = M.encode_problem(cfg, p, img, s, g)
        cond = jax.lax.stop_gradient(cond)  # cut the global (FiLM) route
        if not via_gather:
            local_map = jax.lax.stop_gradient(local_map)
        feats = M.local_features(cfg, local_map, jnp.asarray(x))
        return jnp.sum(M.predict_noise_from_cond(cfg, p, x, k, cond, feats) ** 2)

    grad = jax.jit(jax.grad(loss), static_argnums=1)  # one program each (eager: op by op)
    grads = grad(params["encoder"], True)
    norm = sum(float(jnp.sum(v**2)) for v in jax.tree.leaves(grads))
    assert norm > 0 and np.isfinite(norm)
    stem = np.asarray(grads["conv1"]["kernel"])
    assert np.abs(stem).max() > 0
    cut = grad(params["encoder"], False)
    assert sum(float(jnp.sum(v**2)) for v in jax.tree.leaves(cut)) == 0.0


def test_bad_inputs_name_the_argument(local_model, tiny, rng):
    cfg, params = local_model
    img, s, g, x, k = random_problem(rng, 1)
    cond, _ = M.encode_problem(cfg, params, img, s, g)
    with pytest.raises(ValueError, match="local"):
        M.predict_noise_from_cond(cfg, params, x, k, cond)  # no local features given
    with pytest.raises(ValueError, match="encode_problem"):
        M.encode_image(cfg, params, img)
    from dippest_jax.diffusion.sampler import check_sampler_config, pallas_ok
    from dippest_jax.exec import ExecConfig

    pallas = SamplerConfig(horizon=16, exec=ExecConfig(conv="pallas"))
    check_sampler_config(cfg, pallas)  # the fused step reads 16 local channels
    with pytest.raises(ValueError, match="local_dim: conv='pallas'"):
        check_sampler_config(_cfg(channels=48), pallas)  # not a power of two
    assert pallas_ok(cfg, 16) and not pallas_ok(_cfg(channels=48), 16)
    with pytest.raises(ValueError, match="local.stride"):
        _cfg(stride=3)
    tcfg, tparams = tiny  # the paper's network takes no local features
    with pytest.raises(ValueError, match="no local map features"):
        M.predict_noise_from_cond(tcfg, tparams, x, k, cond[:, : tcfg.unet.global_cond_dim], x)


def test_clearance_paths_keep_off_obstacles_and_keep_the_problems():
    plain = make_problems(7, 24, chunk=32)
    clear = make_problems(7, 24, clearance=2.0, fields=True, chunk=32)
    for k in ("free", "start", "goal", "length", "family"):
        np.testing.assert_array_equal(plain[k], clear[k])
    w = clearance_weight(plain["free"], 2.0)
    assert w.min() >= 1.0 and w.max() <= 1.5

    def mean_weight(p):
        out = []
        for i in range(24):
            q = np.round(p["path"][i, : p["n_points"][i]]).astype(int)
            assert plain["free"][i][q[:, 1], q[:, 0]].all()  # every cell of the path is free
            out.append(w[i][q[:, 1], q[:, 0]].mean())
        return np.mean(out)

    assert mean_weight(clear) < mean_weight(plain)
    # the stored fields: 0 at their own endpoint, unknown on obstacles
    ds, known = field_values(clear["dist_start"])
    dg, _ = field_values(clear["dist_goal"])
    for i in range(24):
        sx, sy = clear["start"][i].astype(int)
        gx, gy = clear["goal"][i].astype(int)
        assert ds[i, sy, sx] == 0 and dg[i, gy, gx] == 0
        assert abs(ds[i, gy, gx] - dg[i, sy, sx]) <= 0.5  # the same weighted cost both ways
    assert (clear["dist_goal"][~clear["free"]] == FIELD_NONE).all()


def test_compact_state_round_trip(tmp_path):
    from dippest_jax.training.train import (
        init_state,
        load_compact_state,
        save_compact_state,
        tiny_train_config,
    )

    tc = tiny_train_config(
        model=dict(width=16, blocks=(1, 1, 1, 1), down_dims=(16,), kernel_size=3, step_embed_dim=16)
    )
    state = init_state(tc)
    # moments of a realistic size, so that bfloat16 storage is exercised
    state = state.replace(
        step=jnp.asarray(7, jnp.int32),
        opt_state=jax.tree.map(
            lambda a: a + 1e-3 if a.dtype == jnp.float32 and a.ndim else a, state.opt_state
        ),
    )
    files = save_compact_state(tmp_path, state, max_bytes=1_200_000)
    assert len(files) > 2 and all(f.stat().st_size < 1_300_000 for f in files)
    back = load_compact_state(tmp_path, init_state(tc))
    assert int(back.step) == 7
    for a, b in zip(
        jax.tree.leaves(state.ema_params), jax.tree.leaves(back.ema_params), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for a, b in zip(jax.tree.leaves(state.params), jax.tree.leaves(back.params), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-2, atol=1e-6)
    for a, b in zip(jax.tree.leaves(state.opt_state), jax.tree.leaves(back.opt_state), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-2)
    (tmp_path / files[-1].name).unlink()
    with pytest.raises(FileNotFoundError, match="missing"):
        load_compact_state(tmp_path, init_state(tc))


def test_the_wavefront_finds_least_cost_distances_around_walls():
    from dippest_jax.model.networks import FIELD_BIG, wavefront

    h = w = 9
    cost = np.ones((1, h, w), np.float32)
    d = np.asarray(wavefront(jnp.asarray(cost), jnp.array([[[0, 0]]]), 16))[0, ..., 0]
    yy, xx = np.mgrid[0:h, 0:w]
    octile = np.maximum(xx, yy) + (np.sqrt(2) - 1) * np.minimum(xx, yy)
    np.testing.assert_allclose(d, octile, rtol=1e-6)
    # a wall of costly cells with one gap at the bottom: the far side is reached through it
    cost[0, :-1, 4] = 100.0
    d = np.asarray(wavefront(jnp.asarray(cost), jnp.array([[[0, 0], [8, 0]]]), 40))[0]
    assert d[0, 8, 0] > 8 + 7  # down to the gap and back up, not the 8 cells straight across
    assert d[0, 8, 0] < 100
    np.testing.assert_allclose(d[0, 8, 1], d[0, 0, 0], atol=1e-5)  # both fields alike: 0 there
    # too few sweeps leave far cells unreached
    far = np.asarray(wavefront(jnp.asarray(cost), jnp.array([[[0, 0]]]), 3))[0, 8, 8, 0]
    assert far == FIELD_BIG
    # directional costs: a wall between columns 3 and 4, costly to cross only
    from dippest_jax.model.networks import WAVE_OFFSETS

    step = np.ones((1, h, w, 8), np.float32)
    for k, (_, dx) in enumerate(WAVE_OFFSETS):
        if dx == -1:  # entering column 4 from column 3, or 3 from 4
            step[0, :-1, 4, k] = 100.0
        if dx == 1:
            step[0, :-1, 3, k] = 100.0
    d = np.asarray(wavefront(jnp.asarray(step), jnp.array([[[0, 0]]]), 40))[0, ..., 0]
    np.testing.assert_allclose(d[:, :4], octile[:, :4], rtol=1e-6)  # its own side: unchanged
    assert 8 + 4 < d[0, 4] < 100  # the far side, through the gap in the bottom row


def test_the_wavefront_early_stop_gives_every_sweeps_fields_bit_for_bit():
    """wavefront(..., check=k) (ExecConfig.wave_check) stops once a group of k sweeps changes
    nothing: the fields of all the sweeps exactly, converged or cut short, batched, and the
    same gradient."""
    from dippest_jax.model.networks import wavefront

    rng = np.random.default_rng(3)
    cost = rng.uniform(0.02, 0.2, (3, 20, 20, 8)).astype(np.float32)
    cost[:, 2:18, 9] = 30.0  # a wall with gaps at both ends
    cost = jnp.asarray(cost)
    seeds = jnp.asarray(rng.integers(0, 20, (3, 2, 2)))
    for sweeps in (5, 13, 64):  # cut short (nothing converged), nearly, and converged
        ref = np.asarray(wavefront(cost, seeds, sweeps))
        for check in (1, 4, 8, 16):
            got = jax.jit(lambda c, s, n=sweeps, k=check: wavefront(c, s, n, k))(cost, seeds)
            np.testing.assert_array_equal(np.asarray(got), ref, err_msg=f"{sweeps} {check}")
    one = np.asarray(wavefront(cost[1:2], seeds[1:2], 64, 8))
    np.testing.assert_array_equal(one[0], np.asarray(wavefront(cost, seeds, 64, 8))[1])
    grad = lambda k: np.asarray(jax.grad(lambda c: wavefront(c, seeds, 64, k).sum())(cost))
    np.testing.assert_array_equal(grad(8), grad(0))


def test_the_pallas_wavefront_gives_the_xla_sweeps_fields_bit_for_bit():
    """wavefront(..., impl="pallas") (ExecConfig.wave_impl; Pallas' interpreter off the GPU):
    one program a map, each stopping at its own fixed point, gives the XLA sweeps' fields
    exactly, converged or cut short, on a map whose cells do not fill a power of two; the same
    gradient; a bad impl or step layout is a clear error."""
    from dippest_jax.exec import ExecConfig
    from dippest_jax.model.networks import FIELD_BIG, _wave_steps, wavefront
    from dippest_jax.model.wave_pallas import lane_parts, num_warps, wave_sweeps

    rng = np.random.default_rng(4)
    cost = rng.uniform(0.02, 0.2, (2, 9, 13, 8)).astype(np.float32)
    cost[:, 1:8, 6] = 30.0  # a wall with gaps at both ends
    cost = jnp.asarray(cost)
    seeds = jnp.asarray([[[0, 0], [12, 8]], [[3, 4], [3, 4]]])
    for sweeps in (4, 40):  # cut short, converged
        ref = np.asarray(wavefront(cost, seeds, sweeps, 8))
        got = np.asarray(wavefront(cost, seeds, sweeps, impl="pallas"))
        np.testing.assert_array_equal(got, ref, err_msg=f"{sweeps} sweeps")
    steps = _wave_steps(cost)
    every = np.minimum(np.asarray(wave_sweeps(steps, seeds, 4, FIELD_BIG, early_stop=False)),
                       FIELD_BIG)  # fmt: skip
    np.testing.assert_array_equal(every, np.moveaxis(np.asarray(wavefront(cost, seeds, 4)), 3, 1))
    want = np.moveaxis(np.asarray(wavefront(cost, seeds, 40)), 3, 1)
    for kw in (dict(hold_steps=False), dict(parts=2), dict(parts=3, early_stop=False)):
        got = np.asarray(wave_sweeps(steps, seeds, 40, FIELD_BIG, **kw))
        np.testing.assert_array_equal(np.minimum(got, FIELD_BIG), want, err_msg=str(kw))
    assert lane_parts(2500) == ((0, 4096),) and lane_parts(2500, 2) == ((0, 2048), (2048, 512))
    assert lane_parts(117, 3) == ((0, 64), (64, 32), (96, 32))
    with pytest.raises(ValueError, match="parts"):
        lane_parts(10, 0)
    grad = lambda i: np.asarray(jax.grad(lambda c: wavefront(c, seeds, 40, impl=i).sum())(cost))
    np.testing.assert_array_equal(grad("pallas"), grad("xla"))
    assert (num_warps(2500), num_warps(10), num_warps(10**5)) == (16, 4, 32)
    with pytest.raises(ValueError, match="impl"):
        wavefront(cost, seeds, 4, impl="cuda")
    with pytest.raises(ValueError, match="steps"):
        wave_sweeps(jnp.zeros((1, 4, 3, 3)), seeds[:1], 4, FIELD_BIG)
    with pytest.raises(ValueError, match="exec.wave_impl"):
        ExecConfig(wave_impl="cuda")
    assert ExecConfig().resolve(backend="cpu").wave_impl == "xla"
    assert ExecConfig().resolve(backend="gpu").wave_impl == "pallas"


def test_trace_route_follows_the_least_cost_route_to_the_goal():
    """networks.trace_route: the chain of each cell's best neighbour toward the goal, traced by
    doubling, equals a step-by-step NumPy descent; the route's step costs add up to d_goal at
    the start; it ends at the goal's cell and repeats it; round a wall it goes through the
    gap."""
    from dippest_jax.model.networks import WAVE_OFFSETS, trace_route, wavefront

    rng = np.random.default_rng(0)
    h, w = 7, 9
    cost = rng.uniform(0.1, 1.0, (1, h, w, 8)).astype(np.float32)
    seeds = np.array([[[1, 2], [7, 5]]], np.int32)  # (x, y): start, goal
    d = np.asarray(wavefront(jnp.asarray(cost), jnp.asarray(seeds), 100))[0, ..., 1]
    cells = np.asarray(trace_route(jnp.asarray(d), jnp.asarray(cost[0]), jnp.asarray(seeds[0])))
    assert cells.shape == (h * w, 2)
    x, y, ref, total = 1, 2, [], 0.0
    for _ in range(h * w):
        if (x, y) != (7, 5):
            nb = [
                (d[y + dy, x + dx] + cost[0, y, x, k] * np.hypot(dy, dx), k, y + dy, x + dx)
                for k, (dy, dx) in enumerate(WAVE_OFFSETS)
                if 0 <= y + dy < h and 0 <= x + dx < w
            ]
            _, k, y2, x2 = min(nb)
            total += cost[0, y, x, k] * np.hypot(*WAVE_OFFSETS[k])
            x, y = x2, y2
        ref.append((x, y))
    np.testing.assert_array_equal(cells, np.array(ref))
    np.testing.assert_allclose(total, d[2, 1], rtol=1e-5)
    assert tuple(cells[-1]) == (7, 5)
    # a wall of costly cells down column 4 with a gap in the bottom row
    wall = np.ones((1, 9, 9), np.float32)
    wall[0, :-1, 4] = 100.0
    step = np.repeat(wall[..., None], 8, -1)
    ends = jnp.array([[[0, 0], [8, 0]]], jnp.int32)
    d = wavefront(jnp.asarray(step), ends, 40)[0, ..., 1]
    route = np.asarray(trace_route(d, jnp.asarray(step[0]), ends[0]))
    assert (route[:, 1].max() == 8) and tuple(route[-1]) == (8, 0)
    assert not any(x == 4 and y < 8 for x, y in route)  # never through the wall


def test_the_wavefront_gradient_equals_differentiating_its_sweeps():
    """The custom gradient (subtree sums over the least-cost tree) against autodiff through
    the unrolled sweeps, for both kinds of cost."""
    from dippest_jax.model.networks import _wave_forward, _wave_steps, wavefront

    seeds = jnp.array([[[3, 0], [20, 20]], [[0, 12], [12, 0]]], jnp.int32)
    w = jax.random.normal(jax.random.key(1), (2, 16, 16, 2))
    for shape in ((2, 16, 16, 8), (2, 16, 16)):
        cost = jax.random.uniform(jax.random.key(0), shape) + 0.1

        def loss(f):
            return lambda c: jnp.sum(w * jnp.minimum(f(c), 4.0))

        ours = jax.grad(loss(lambda c: wavefront(c, jnp.minimum(seeds, 15), 24)))(cost)
        ref = jax.grad(
            loss(
                lambda c: jnp.moveaxis(
                    _wave_forward(_wave_steps(c), jnp.minimum(seeds, 15), 24)[0], 1, 3
                )
            )
        )(cost)
        np.testing.assert_allclose(np.asarray(ours), np.asarray(ref), atol=1e-4)
        assert float(jnp.abs(ref).max()) > 1


def test_a_propagating_head_feeds_its_fields_to_the_waypoints(rng):
    from dippest_jax.model.config import FIELD_FEATURES
    from dippest_jax.model.networks import FIELD_CLIP

    cfg = _cfg(propagate=24)
    params = M.init_params(cfg, jax.random.key(2))
    assert "cost" in params["local"] and "fields" not in params["local"]
    img, s, g, _, _ = random_problem(rng, 2)
    cond, fmap, fields = M.encode_problem(cfg, params, img, s, g, with_fields=True)
    assert fmap.shape[-1] == 16 and fields.shape == fmap.shape[:3] + (2,)
    feats = np.asarray(fmap[..., 16 - FIELD_FEATURES :])
    np.testing.assert_allclose(feats[..., :2], np.minimum(np.asarray(fields), FIELD_CLIP))
    assert np.all(np.abs(feats[..., 2:]) <= 1 + 1e-5)
    # each field is 0 at its own endpoint's cell
    assert np.isclose(np.asarray(fields).min(axis=(1, 2)), 0).all()
    # the encoder is trained through the propagated fields
    grad = jax.grad(
        lambda p: jnp.sum(M.encode_problem(cfg, p, img, s, g, with_fields=True)[2][..., 1])
    )(params)
    assert float(jnp.abs(grad["local"]["cost"]["kernel"]).sum()) > 0
    with pytest.raises(ValueError, match="propagate"):
        _cfg(channels=16, propagate=-1)


@pytest.mark.slow  # test_a_propagating_head_feeds_its_fields_to_the_waypoints at stride 1
def test_a_full_resolution_head_propagates_over_every_pixel(rng):
    cfg = _cfg(stride=1, propagate=8)
    params = M.init_params(cfg, jax.random.key(3))
    assert {"stem0", "stem1", "cost"} <= set(params["local"])
    img, s, g, _, _ = random_problem(rng, 2)
    _, fmap, fields = M.encode_problem(cfg, params, img, s, g, with_fields=True)
    h, w = cfg.layout.image_size
    assert fmap.shape == (2, h, w, 16) and fields.shape == (2, h, w, 2)
    # the goal's field is 0 at the goal's own pixel
    px = np.clip(np.round(np.asarray(M.net_to_pixels(cfg, g))), 0, [w - 1, h - 1]).astype(int)
    f = np.asarray(fields)
    assert all(f[b, px[b, 1], px[b, 0], 1] == 0 for b in range(2))
    # the cost reads the full-resolution convolutions of the image
    grad = jax.grad(
        lambda p: jnp.sum(
            jnp.minimum(M.encode_problem(cfg, p, img, s, g, with_fields=True)[2], 1.0)
        )
    )(params)
    assert float(jnp.abs(grad["local"]["stem0"]["kernel"]).sum()) > 0
    with pytest.raises(ValueError, match="local.stride"):
        _cfg(stride=1)


def test_a_planner_runs_its_network_at_another_input_size(rng):
    """Planner.at_size: the same weights on images of another side, the wavefront's sweeps
    scaled with it (or as given); it plans finite paths on the caller's images; a network
    without local features is refused by name."""
    from dippest_jax.planning.planner import Planner

    lay = M.LayoutConfig(image_size=(32, 32))
    cfg = M.make_config(**TINY_NET, local={"channels": 16, "propagate": 8}, layout=lay)
    params = M.init_params(cfg, jax.random.key(2))
    planner = Planner(cfg, params, "tiny", horizon_buckets=(16,))
    small = planner.at_size(16)
    assert small.cfg.layout.image_size == (16, 16) and small.cfg.local.propagate == 4
    assert small.params is params and small.horizon_buckets == (16,)
    assert small.cfg.replace(layout=cfg.layout, local=cfg.local) == cfg
    assert planner.at_size(64, 12).cfg.local.propagate == 12
    img = rng.integers(0, 256, (1, 32, 32, 3)).astype(np.uint8)
    res = small.plan(img, np.float32([[3, 3]]), np.float32([[28, 28]]), jax.random.key(0))
    assert np.isfinite(np.asarray(res.paths)).all() and res.paths.shape[-1] == 2
    with pytest.raises(ValueError, match="image_size"):
        planner.at_size(8)
    paper = M.make_config(**TINY_NET)
    flat = Planner(paper, M.init_params(paper, jax.random.key(0)), "paper")
    with pytest.raises(ValueError, match="not a map-reading network"):
        flat.at_size(64)
