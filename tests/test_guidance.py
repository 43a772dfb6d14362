"""Obstacle-cost guidance (dippest_jax.diffusion.guidance): the cost map, the band step, the guided
noise estimate, its wiring into the sampler and planner, and that it helps the shipped
checkpoint."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax.diffusion.guidance import (
    GuidanceConfig,
    descend,
    gradient_field,
    guide_eps,
    obstacle_cost,
)
from dippest_jax.diffusion.sampler import SamplerConfig, check_sampler_config, sample_from_cond
from dippest_jax.diffusion.schedulers import alphas_at, make_scheduler, pred_x0
from dippest_jax.planning.planner import Planner
from dippest_jax.planning.validity import score_path


def _block_map():
    free = np.ones((100, 100), bool)
    free[40:60, 40:60] = False  # a 20 px square in the middle
    return free


def test_obstacle_cost_is_high_in_obstacles_and_at_the_border():
    cost = np.asarray(obstacle_cost(jnp.asarray(_block_map())))
    assert cost.shape == (100, 100) and np.isfinite(cost).all()
    assert cost[50, 50] > 0.8  # deep inside the square (the widest blur spills out)
    assert cost[50, 20] < 0.02 and cost[20, 50] < 0.02  # free space between square and border
    assert cost[50, 0] > 0.3  # the outside counts as obstacle
    assert cost[50, 41] > cost[50, 38] > cost[50, 30]  # falls off away from the square
    with pytest.raises(ValueError, match="free"):
        obstacle_cost(jnp.ones((2, 10, 10), bool))


def test_band_step_pushes_a_path_out_of_an_obstacle_and_holds_the_endpoints():
    free = _block_map()
    cost = obstacle_cost(jnp.asarray(free))
    t = jnp.linspace(0.0, 1.0, 48)[:, None]
    path = jnp.array([20.0, 52.0]) * (1 - t) + jnp.array([80.0, 52.0]) * t  # through the square
    out = np.asarray(descend(GuidanceConfig(scale=30.0, iters=400), gradient_field(cost), path))
    np.testing.assert_array_equal(out[[0, -1]], np.asarray(path)[[0, -1]])
    blocked = lambda p: int(
        (~free[np.round(p[:, 1]).astype(int), np.round(p[:, 0]).astype(int)]).sum()
    )
    assert blocked(np.asarray(path)) > 10
    assert blocked(out) == 0  # every point left the square
    assert bool(score_path(jnp.asarray(free), jnp.asarray(out), path[0], path[-1])["valid"])
    assert np.asarray(out)[1:-1, 1].mean() > 60  # around the near (lower) side, y grows down
    # the loop unrolled (ExecConfig.band_unroll, a GPU's default) computes the same steps
    g = GuidanceConfig(scale=30.0, iters=40)
    one = np.asarray(descend(g, gradient_field(cost), path))
    np.testing.assert_allclose(np.asarray(descend(g, gradient_field(cost), path, unroll=16)), one,
                               atol=1e-4)  # fmt: skip


def test_the_band_kernel_takes_the_loops_steps():
    """band_pallas.descend (ExecConfig.band_impl "pallas"; Pallas' interpreter here) moves the
    points as guidance.descend does, with the progress term, a traced scale, batched, and on
    a horizon that is not a power of two (padded inside); a field without the channels the
    guidance reads is an error."""
    from dippest_jax.diffusion import band_pallas

    rng = np.random.default_rng(0)
    t = jnp.linspace(0.0, 1.0, 32)[:, None]
    path = jnp.array([10.0, 20.0]) * (1 - t) + jnp.array([85.0, 70.0]) * t
    paths = jnp.stack([path, path + 2.0, path - 3.0])
    scales = jnp.array([2.0, 0.5, 1.0])
    for progress, c in ((0.0, 2), (30.0, 8)):
        g = GuidanceConfig(scale=2.0, iters=24, progress=progress, progress_cap=1.0)
        field = jnp.asarray(rng.normal(0.0, 0.02, (60, 80, c)).astype(np.float32))
        ref = jax.vmap(lambda p, s, g=g, f=field: descend(g, f, p, s))(paths, scales)
        band = lambda p, s, g=g, f=field: descend(g, f, p, s, impl="pallas")
        got = jax.jit(jax.vmap(band))(paths, scales)
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), atol=1e-4)
        assert float(jnp.max(jnp.abs(ref - paths))) > 0.1  # the band did move the points
    odd = path[:24]  # 24 points: padded to 32 in the kernel
    ref = np.asarray(descend(g, field, odd))
    np.testing.assert_allclose(np.asarray(band_pallas.descend(g, field, odd)), ref, atol=1e-4)
    assert np.abs(ref - np.asarray(odd)).max() > 0.1
    with pytest.raises(ValueError, match="field: expected 8 channels"):
        band_pallas.descend(g, field[..., :2], path)
    with pytest.raises(ValueError, match="impl"):
        descend(g, field, path, impl="cuda")


def test_guided_planning_with_the_band_kernel_equals_the_loop(tiny):
    from dippest_jax.exec import ExecConfig

    cfg, params = tiny
    free = _block_map()
    img = np.repeat(np.where(free, 255, 0).astype(np.uint8)[None, ..., None], 3, -1)
    s, g = np.float32([[20, 52]]), np.float32([[80, 52]])
    keys = jax.random.split(jax.random.key(2), 1)
    planner = Planner(cfg, params, "tiny", horizon_buckets=(16, 32))
    out = {}
    for impl in ("xla", "pallas"):
        out[impl] = np.asarray(
            planner.plan(
                img,
                s,
                g,
                keys,
                guidance=30.0,
                num_samples=2,
                horizon=32,
                exec=ExecConfig(band_impl=impl),
            ).samples  # fmt: skip
        )
    np.testing.assert_allclose(out["pallas"], out["xla"], atol=1e-3)


def test_guided_eps_gives_the_moved_clean_path():
    sched = make_scheduler("ddim", 10)
    t = sched.timesteps[3]
    a_t = alphas_at(sched, t)[0]
    rng = np.random.default_rng(0)
    x_t = jnp.asarray(rng.normal(size=(16, 2)) * 0.5, jnp.float32)
    eps = jnp.asarray(rng.normal(size=(16, 2)), jnp.float32)
    cost = obstacle_cost(jnp.asarray(_block_map()))
    to_px = lambda n: (n + 1.0) * 49.5
    to_net = lambda p: p / 49.5 - 1.0
    g = GuidanceConfig(scale=30.0)
    x0 = pred_x0(sched, eps, t, x_t, a_t)
    np.testing.assert_allclose(  # the scheduler's estimate, clipped to its range
        np.asarray(x0),
        np.clip((np.asarray(x_t) - np.sqrt(1 - a_t) * np.asarray(eps)) / np.sqrt(a_t), -1, 1),
        atol=1e-5,
    )
    eps_g = guide_eps(g, gradient_field(cost), x0, x_t, a_t, to_px, to_net)
    want = to_net(descend(g, gradient_field(cost), to_px(x0)))
    got = (x_t - jnp.sqrt(1 - a_t) * eps_g) / jnp.sqrt(a_t)  # what the scheduler will see
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=1e-4)


def test_guidance_config_and_missing_cost_maps_are_clear_errors(tiny):
    cfg, params = tiny
    for bad, field in (
        (GuidanceConfig(scale=-1.0), "scale"),
        (GuidanceConfig(scale=1.0, iters=0), "iters"),
        (GuidanceConfig(scale=1.0, smooth=0.5), "smooth"),
        (GuidanceConfig(scale=1.0, sigmas=()), "sigmas"),
        (GuidanceConfig(scale=1.0, spread=(1.0, -0.5)), "spread"),
        (GuidanceConfig(scale=1.0, spread=[1.0]), "spread"),
        (GuidanceConfig(scale=1.0, route=float("nan")), "route"),
    ):
        with pytest.raises(ValueError, match=f"guidance.{field}"):
            check_sampler_config(cfg, SamplerConfig(horizon=16, guidance=bad))
    scfg = SamplerConfig(horizon=16, guidance=GuidanceConfig(scale=1.0))
    cond = jnp.zeros((1, cfg.unet.global_cond_dim))
    with pytest.raises(ValueError, match="costs"):
        z, keys = jnp.zeros((1, 2)), jax.random.split(jax.random.key(0), 1)
        sample_from_cond(cfg, scfg, params, cond, z, z, keys, costs=None)
    with pytest.raises(ValueError, match="guidance.route"):  # a network without fields
        z, keys = jnp.zeros((1, 2)), jax.random.split(jax.random.key(0), 1)
        route = SamplerConfig(horizon=16, guidance=GuidanceConfig(scale=1.0, route=2.0))
        sample_from_cond(cfg, route, params, cond, z, z, keys, costs=jnp.zeros((1, 8, 8)))
    planner = Planner(cfg, params, "tiny", horizon_buckets=(16,))
    img = np.full((1, 100, 100, 3), 255, np.uint8)
    with pytest.raises(TypeError, match="guidance"):
        planner.plan(
            img, np.float32([[10, 10]]), np.float32([[80, 80]]), jax.random.key(0), guidance="on"
        )


def test_guided_planning_batched_equals_single_and_stays_finite(tiny):
    cfg, params = tiny
    planner = Planner(cfg, params, "tiny", horizon_buckets=(16, 32))
    free = _block_map()
    img = np.repeat(np.where(free, 255, 0).astype(np.uint8)[None, ..., None], 3, -1)
    imgs = np.concatenate([img, img[:, ::-1]])
    s, g = np.float32([[20, 52], [20, 30]]), np.float32([[80, 52], [70, 80]])
    keys = jax.random.split(jax.random.key(1), 2)
    both = planner.plan(imgs, s, g, keys, guidance=30.0, num_samples=2, horizon=32)
    assert np.isfinite(np.asarray(both.samples)).all()
    for i in range(2):
        one = planner.plan(imgs[i : i + 1], s[i : i + 1], g[i : i + 1], keys[i : i + 1],
                           guidance=30.0, num_samples=2, horizon=32)  # fmt: skip
        np.testing.assert_allclose(
            np.asarray(one.samples[0]), np.asarray(both.samples[i]), atol=1e-3
        )
    off = planner.plan(imgs, s, g, keys, guidance=0.0, num_samples=2, horizon=32)
    assert not np.allclose(np.asarray(off.samples), np.asarray(both.samples))


@pytest.mark.slow  # an option the shipped guidance leaves off
def test_a_spread_guides_each_sample_at_its_own_scale(tiny):
    """``GuidanceConfig.spread``: sample i is the sample that guidance of scale * spread[i % n]
    gives it (the same keys), a factor 0 the unguided sample; spread (1.0,) changes nothing."""
    cfg, params = tiny
    planner = Planner(cfg, params, "tiny", horizon_buckets=(16,))
    free = _block_map()
    img = np.repeat(np.where(free, 255, 0).astype(np.uint8)[None, ..., None], 3, -1)
    s, g = np.float32([[20, 52]]), np.float32([[80, 52]])
    key = jax.random.key(2)
    run = lambda gd: np.asarray(planner.plan(img, s, g, key, guidance=gd, num_samples=3).samples)
    full, off = run(30.0), run(0.0)
    mixed = run(GuidanceConfig(scale=30.0, spread=(1.0, 0.0)))
    np.testing.assert_allclose(mixed[0, [0, 2]], full[0, [0, 2]], atol=1e-5)
    np.testing.assert_allclose(mixed[0, 1], off[0, 1], atol=1e-5)
    np.testing.assert_allclose(run(GuidanceConfig(scale=30.0, spread=(1.0,))), full, atol=1e-6)


def test_the_default_planner_reads_the_map_with_its_recorded_guidance():
    """The default checkpoint (``dipper_wave``) on 16 problems of a seed used nowhere
    else, DDIM-10, 1 sample, inpainting: measured 4 unguided against 15 with the guidance it
    records on this repository's CPU."""
    from dippest_jax.planning.planner import DEFAULT_CHECKPOINT, load_planner
    from dippest_jax.training.data import make_problems
    from dippest_jax.training.evaluate import evaluate, problem_kw

    planner = load_planner()
    assert Path(planner.source) == DEFAULT_CHECKPOINT and planner.guidance.route_start > 0
    probs = make_problems(4_000_000, 16, chunk=40, **problem_kw(planner))
    plain = evaluate(planner, probs, guidance=0.0)["valid"]
    guided = evaluate(planner, probs)["valid"]
    assert guided.sum() >= 12 and guided.sum() >= plain.sum() + 6, (plain.sum(), guided.sum())


def test_the_route_valley_is_zero_on_the_route_and_steers_a_propagating_network():
    """GuidanceConfig.route: the valley d_start + d_goal - min from a propagating network's
    fields, and a plan guided by it differs from one without it (the same keys)."""
    from dippest_jax import model as M
    from dippest_jax.diffusion.guidance import route_cost
    from tests.helpers import TINY_NET

    # fields of a straight corridor from (0, 0) to (7, 0): d_s = x, d_g = 7 - x on row 0
    fmap = np.zeros((8, 8, 16), np.float32)
    xx = np.arange(8, dtype=np.float32)[None, :].repeat(8, 0)
    yy = np.arange(8, dtype=np.float32)[:, None].repeat(8, 1)
    fmap[..., 10] = np.hypot(xx, yy) / 10
    fmap[..., 11] = np.hypot(7 - xx, yy) / 10
    v = np.asarray(route_cost(jnp.asarray(fmap), (8, 8)))
    np.testing.assert_allclose(v[0], 0.0, atol=1e-6)
    assert (v[1:].min(axis=1) > 0).all() and np.all(np.diff(v[:, 3]) > 0)
    cfg = M.make_config(**TINY_NET, local={"channels": 16, "propagate": 8})
    planner = Planner(cfg, M.init_params(cfg, jax.random.key(3)), "tiny", horizon_buckets=(16,))
    free = _block_map()
    img = np.repeat(np.where(free, 255, 0).astype(np.uint8)[None, ..., None], 3, -1)
    s, g = np.float32([[20, 52]]), np.float32([[80, 52]])
    run = lambda gd: np.asarray(planner.plan(img, s, g, jax.random.key(4), guidance=gd).paths)
    plain, routed = run(GuidanceConfig(scale=5.0)), run(GuidanceConfig(scale=5.0, route=20.0))
    assert np.isfinite(routed).all() and not np.allclose(plain, routed)
    paced = run(GuidanceConfig(scale=5.0, route=20.0, progress=2.0))
    assert np.isfinite(paced).all() and not np.allclose(paced, routed)
    # a planner that records a route weight keeps it when a call names only a scale
    planner.guidance = GuidanceConfig(scale=30.0, route=20.0)
    np.testing.assert_array_equal(run(5.0), routed)


def test_the_progress_term_spreads_the_waypoints_along_the_route_in_order():
    """GuidanceConfig.progress: on a straight corridor's fields (d_s = x / 10, d_g = (7 - x) /
    10) the band with no obstacle cost and no smoothing moves waypoint i to x = 7 i / (T - 1)."""
    from dippest_jax.diffusion.guidance import check_guidance_config, route_fields

    fmap = np.zeros((8, 8, 16), np.float32)
    xx = np.arange(8, dtype=np.float32)[None, :].repeat(8, 0)
    fmap[..., 10], fmap[..., 11] = xx / 10, (7 - xx) / 10
    field = jnp.concatenate([jnp.zeros((8, 8, 2)), route_fields(jnp.asarray(fmap), (8, 8))], -1)
    p = jnp.asarray(np.stack([np.r_[0.0, np.full(6, 1.0), 7.0], np.full(8, 3.0)], -1))
    g = GuidanceConfig(scale=10.0, iters=60, smooth=0.0, progress=1.0)
    q = np.asarray(descend(g, field, p))
    np.testing.assert_allclose(q[:, 0], 7 * np.arange(8) / 7, atol=1e-3)
    np.testing.assert_allclose(q[:, 1], 3.0)
    with pytest.raises(ValueError, match="guidance.progress"):
        check_guidance_config(GuidanceConfig(progress=-1.0))


def test_the_shipped_map_reading_checkpoint_plans_round_a_wall_with_its_recorded_guidance():
    """checkpoints/dipper_wave plans with the guidance it records (256 band steps, route
    and progress terms): a wall across the straight line with one gap is planned round, and
    the plan is valid on the map."""
    from dippest_jax.planning.planner import REPO_ROOT, load_planner

    planner = load_planner(REPO_ROOT / "checkpoints" / "dipper_wave")
    g = planner.guidance
    assert g.iters == 256 and g.route > 0 and g.progress > 0 and g.sigmas == (1.0,)
    assert g.route_start > 0  # each sample starts from its route
    free = np.ones((100, 100), bool)
    free[48:53, 0:70] = False  # a wall from the left edge, open on the right
    img = np.repeat(np.where(free, 255, 0).astype(np.uint8)[None, ..., None], 3, -1)
    s, e = np.float32([[30, 20]]), np.float32([[30, 80]])
    res = planner.plan(img, s, e, jax.random.key(0), free_masks=free[None])
    assert bool(res.valid[0]), np.asarray(res.paths[0])
    assert float(np.asarray(res.paths[0])[:, 0].max()) > 70  # it goes through the gap


def test_the_shipped_batch_planner_plans_round_a_wall_in_two_steps():
    """checkpoints/dipper_wave_fast100 (dipper_wave_fast's weights on 100 px maps) records a
    guidance of 16 band steps for DDIM-2: with it, in two denoising steps, the wall of the test
    above is planned round through its gap (mask computed inside the plan's program)."""
    from dippest_jax.planning.planner import REPO_ROOT, load_planner

    planner = load_planner(REPO_ROOT / "checkpoints" / "dipper_wave_fast100")
    assert planner.cfg.layout.image_size == (100, 100) and planner.cfg.local.propagate == 128
    g = planner.guidance
    assert g.iters == 16 and g.route > 0 and g.route_start > 0
    free = np.ones((100, 100), bool)
    free[48:53, 0:70] = False
    img = np.repeat(np.where(free, 255, 0).astype(np.uint8)[None, ..., None], 3, -1)
    s, e = np.float32([[30, 20]]), np.float32([[30, 80]])
    res = planner.plan(img, s, e, jax.random.key(0), steps=2)
    assert bool(res.valid[0]), np.asarray(res.paths[0])
    assert float(np.asarray(res.paths[0])[:, 0].max()) > 70


def _two_routed_problems(cfg):
    """A planner of ``cfg`` (untrained, one horizon bucket of 16) and two problems on the block
    map, the second mirrored: (planner, image [1, ...], images [2, ...], starts, goals, keys)."""
    from dippest_jax import model as M

    planner = Planner(cfg, M.init_params(cfg, jax.random.key(3)), "tiny", horizon_buckets=(16,))
    img = np.repeat(np.where(_block_map(), 255, 0).astype(np.uint8)[None, ..., None], 3, -1)
    imgs = np.concatenate([img, img[:, ::-1]])
    s, e = np.float32([[20, 52], [20, 30]]), np.float32([[80, 52], [70, 80]])
    return planner, img, imgs, s, e, jax.random.split(jax.random.key(4), 2)


def test_route_noise_gives_each_sample_its_own_route_and_keeps_the_first():
    """GuidanceConfig.route_noise: the first sample is the plan without it (the same keys),
    the others follow fields of perturbed costs; batched equals single; bad values and
    networks without propagated fields are clear errors."""
    from dippest_jax import model as M
    from dippest_jax.diffusion.guidance import check_guidance_config, route_noise
    from tests.helpers import TINY_NET

    g = GuidanceConfig(scale=5.0, route=20.0, progress=2.0, route_noise=1.0)
    n = np.asarray(route_noise(g, jax.random.key(0), 3, 8, 8))
    assert n.shape == (3, 8, 8) and np.all(n[0] == 0) and np.isfinite(n).all()
    assert 0.3 < n[1:].std() < 3.0
    cfg = M.make_config(**TINY_NET, local={"channels": 16, "propagate": 8})
    planner, img, imgs, s, e, keys = _two_routed_problems(cfg)

    def run(gd, sl=slice(None)):
        kw = dict(guidance=gd, num_samples=3, horizon=16)
        return np.asarray(planner.plan(imgs[sl], s[sl], e[sl], keys[sl], **kw).samples)

    # a light route weight: strong route terms on an untrained network amplify float rounding
    mild = GuidanceConfig(scale=5.0, route=0.5, route_noise=1.0)
    plain = run(GuidanceConfig(scale=5.0, route=0.5))
    noisy = run(mild)
    assert np.isfinite(noisy).all()
    np.testing.assert_allclose(noisy[:, 0], plain[:, 0], atol=1e-4)
    assert not np.allclose(noisy[:, 1:], plain[:, 1:], atol=1e-2)
    # each problem's perturbations come from its own key: batched equals single
    np.testing.assert_allclose(run(mild, slice(1, 2))[0], noisy[1], atol=0.02)
    for bad in (GuidanceConfig(route_noise=-1.0), GuidanceConfig(route_noise_cells=0.0)):
        with pytest.raises(ValueError, match="guidance.route_noise"):
            check_guidance_config(bad)
    from dippest_jax.planning.dippest import DiPPeSTConfig

    with pytest.raises(ValueError, match="guidance.route_noise"):  # global plans only
        DiPPeSTConfig(model=cfg, guidance=g)
    flat = Planner(M.make_config(**TINY_NET), planner.params, "tiny", horizon_buckets=(16,))
    with pytest.raises(ValueError, match="route_noise"):
        flat.params = M.init_params(flat.cfg, jax.random.key(0))
        flat.plan(img, s[:1], e[:1], keys[:1], guidance=GuidanceConfig(scale=5.0, route_noise=1.0))


def test_route_start_begins_each_sample_on_its_route():
    """GuidanceConfig.route_start: the route path runs from the start through the traced cells'
    centres to the goal at <= 1 network px a point, padded by the goal; the sampler runs the
    fraction asked of the reverse process (at least one step) from it; batched equals single;
    bad values and the local planner are clear errors."""
    from dippest_jax import model as M
    from dippest_jax.diffusion.guidance import check_guidance_config
    from dippest_jax.diffusion.sampler import _route_path
    from dippest_jax.model.networks import wavefront
    from tests.helpers import TINY_NET

    cfg = M.make_config(**TINY_NET, local={"channels": 16, "propagate": 8})
    hh, ww = cfg.layout.image_size
    h, w = hh // 2, ww // 2  # the stride-2 feature map
    cost = jnp.ones((h, w, 8), jnp.float32)
    seeds = jnp.array([[1, 1], [w - 2, 1]], jnp.int32)  # along row 1
    d = wavefront(cost[None], seeds[None], 64)[0, ..., 1]
    start_px, goal_px = np.float32([2.6, 2.4]), np.float32([ww - 4.5, 2.8])
    net = lambda p: M.pixels_to_net(cfg, jnp.asarray(p))
    t = 8 * (ww // 8 + 2)  # room for the route at 1 px a point
    path = np.asarray(M.net_to_pixels(cfg, _route_path(cfg, t, d, cost, seeds, net(start_px),
                                                       net(goal_px))))  # fmt: skip
    np.testing.assert_allclose(path[0], start_px, atol=1e-4)
    np.testing.assert_allclose(path[-1], goal_px, atol=1e-4)
    step = np.linalg.norm(np.diff(path, axis=0), axis=-1)
    assert step.max() <= 1.0 + 1e-4 and (step[-5:] < 1e-5).all()  # padded by the goal
    assert np.abs(path[:, 1] - 2.5).max() < 0.6  # along the row of cells' centres
    short = np.asarray(M.net_to_pixels(cfg, _route_path(cfg, 16, d, cost, seeds, net(start_px),
                                                        net(goal_px))))  # fmt: skip
    np.testing.assert_allclose(short[[0, -1]], [start_px, goal_px], atol=1e-4)  # spread out
    g = GuidanceConfig(scale=5.0, route_start=0.1)
    assert g.route_warm_steps(10) == 1 and g.route_warm_steps(100) == 10
    assert GuidanceConfig(scale=5.0, route_start=0.01).route_warm_steps(10) == 1
    assert GuidanceConfig(route_start=0.5).route_warm_steps(10) is None  # guidance off
    planner, _, imgs, s, e, keys = _two_routed_problems(cfg)

    def run(gd, sl=slice(None)):  # as in the route-noise test: its plain plan is compiled
        kw = dict(guidance=gd, num_samples=3, horizon=16)
        return np.asarray(planner.plan(imgs[sl], s[sl], e[sl], keys[sl], **kw).samples)

    plain = run(GuidanceConfig(scale=5.0, route=0.5))
    routed = run(GuidanceConfig(scale=5.0, route=0.5, route_start=0.2))
    assert np.isfinite(routed).all() and not np.allclose(routed, plain, atol=1e-2)
    np.testing.assert_allclose(
        run(GuidanceConfig(scale=5.0, route=0.5, route_start=0.2), slice(1, 2))[0],
        routed[1],
        atol=0.02,
    )
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="guidance.route_start"):
            check_guidance_config(GuidanceConfig(route_start=bad))
    from dippest_jax.planning.dippest import DiPPeSTConfig

    with pytest.raises(ValueError, match="guidance.route_start"):
        DiPPeSTConfig(model=cfg, guidance=GuidanceConfig(scale=5.0, route_start=0.1))


def test_the_progress_cap_bounds_the_field_gradients_and_keeps_their_direction():
    """GuidanceConfig.progress_cap: fields that jump between two cells (a wall in a maze) have
    steep gradients once resized; capped, no gradient is longer than cap / max(H, W), each
    keeps its direction, and those already shorter are unchanged."""
    from dippest_jax.diffusion.guidance import check_guidance_config, route_fields

    fmap = np.zeros((8, 8, 16), np.float32)
    xx = np.arange(8, dtype=np.float32)[None, :].repeat(8, 0)
    fmap[..., 10] = xx / 80 + np.where(xx >= 4, 1.0, 0.0)  # a jump of 1 between cells 3 and 4
    fmap[..., 11] = (7 - xx) / 80 + np.where(xx < 4, 1.0, 0.0)
    raw = np.asarray(route_fields(jnp.asarray(fmap), (32, 32)))
    cap = np.asarray(route_fields(jnp.asarray(fmap), (32, 32), cap=1.0))
    np.testing.assert_array_equal(cap[..., :2], raw[..., :2])  # the fields themselves
    most = 1.0 / 32
    for k in (2, 4):
        r, c = raw[..., k : k + 2], cap[..., k : k + 2]
        assert np.linalg.norm(r, axis=-1).max() > 5 * most  # the jump is steep
        assert np.linalg.norm(c, axis=-1).max() <= most * (1 + 1e-5)
        short = np.linalg.norm(r, axis=-1) <= most
        np.testing.assert_allclose(c[short], r[short], atol=1e-7)
        cross = r[..., 0] * c[..., 1] - r[..., 1] * c[..., 0]
        np.testing.assert_allclose(cross, 0.0, atol=1e-6)
        assert np.all(np.sum(r * c, -1) >= 0)
    with pytest.raises(ValueError, match="guidance.progress_cap"):
        check_guidance_config(GuidanceConfig(progress_cap=-1.0))


def test_frame_guidance_keeps_the_recorded_settings_without_the_global_plan_terms(tiny):
    """DiPPeST's frames (and eval-sim's --guidance): 'recorded' is the checkpoint's guidance
    less its route noise and route start, a scale replaces only the scale, 'none' and 0 turn it
    off, and a bad value is refused by name."""
    from dippest_jax.planning.dippest import DiPPeSTConfig, frame_guidance
    from dippest_jax.sim.evaluate import PlannerKnobs

    rec = GuidanceConfig(
        scale=5.0, route=2.0, progress=30.0, iters=16, route_noise=0.5, route_start=0.2
    )
    g = frame_guidance(rec, "recorded")
    assert (g.scale, g.route, g.progress, g.iters) == (5.0, 2.0, 30.0, 16)
    assert g.route_noise == 0.0 and g.route_start == 0.0
    # a frame accepts it (it refuses route noise and route start)
    DiPPeSTConfig(model=tiny[0], guidance=g)
    assert frame_guidance(rec, 10).scale == 10.0 and frame_guidance(rec, 10).route == 2.0
    assert not frame_guidance(rec, "none").on and not frame_guidance(rec, 0).on
    assert not frame_guidance(GuidanceConfig(), "recorded").on
    own = GuidanceConfig(scale=1.0)
    assert frame_guidance(rec, own) is own
    for bad in ("loud", -1.0, True):
        with pytest.raises(ValueError, match="guidance: expected 'recorded', 'none'"):
            frame_guidance(rec, bad)
    with pytest.raises(ValueError, match="guidance: expected"):
        PlannerKnobs(guidance="loud")


def test_per_sample_routes_reuse_the_encoders_fields_with_the_same_result():
    """The sampler's per-sample routes take the encoder's own fields for the first sample (and,
    without route noise, for every sample) instead of propagating the same costs again: the
    local maps, fields and costs equal those of propagating every sample."""
    from dippest_jax.diffusion.sampler import _rerouted_maps
    from dippest_jax.model.networks import wavefront

    h, w, sweeps = 12, 10, 24
    cost = jax.random.uniform(jax.random.key(0), (h, w, 8), minval=0.05, maxval=1.0)
    seeds = jnp.array([[1, 2], [8, 10]], jnp.int32)
    local_map = jax.random.normal(jax.random.key(1), (h, w, 16))
    d0 = wavefront(cost[None], seeds[None], sweeps)[0]
    for noise in (0.0, 0.5):
        g = GuidanceConfig(scale=2.0, route=1.0, route_noise=noise, route_start=0.2)
        key = jax.random.key(2)
        full = _rerouted_maps(g, 3, sweeps, 0, "xla", key, local_map, cost, seeds)
        reused = _rerouted_maps(g, 3, sweeps, 0, "xla", key, local_map, cost, seeds, d0)
        for a, b in zip(full, reused, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert (noise > 0) == (not np.array_equal(full[1][1], full[1][0]))
