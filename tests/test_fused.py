"""The fused Pallas U-Net step (``conv_impl="pallas"``, run here in Pallas' interpreter) against
the flax network, and its layout helpers."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax.diffusion.sampler import SamplerConfig, make_sample_fn
from dippest_jax.model import film_table, fused, predict_noise_from_film


def _film(cfg, params, steps):
    ts = jnp.asarray(steps, jnp.int32)
    cond = jax.random.normal(jax.random.key(1), (1, cfg.unet.global_cond_dim))
    return film_table(cfg, params, ts, jnp.broadcast_to(cond, (ts.shape[0], cond.shape[1])))


def _flax_eps(cfg, params, x, film, row):
    def eps(params, x, film):  # jitted: run op by op it takes longer than compiling
        f = {k: jnp.broadcast_to(v[row], (x.shape[0], v.shape[1])) for k, v in film.items()}
        return predict_noise_from_film(cfg, params, x, f, "xla", "xla", False)

    return jax.jit(eps)(params, x, film)


def _assert_fused_equals_network(cfg, params, x, film, row, atol=1e-5):
    """The fused step (Pallas' interpreter) at FiLM row ``row`` equals the flax network."""
    fp = fused.prepare_params(params["unet"])
    step = jax.jit(
        lambda x: fused.unet_eps(cfg.unet, fp, x, film, jnp.array([row]), interpret=True)
    )
    got, want = step(x), _flax_eps(cfg, params, x, film, row)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-4, atol=atol)
    return np.asarray(got)


def test_fused_step_equals_the_network(tiny, horizon=8):
    """Horizon 8 puts the lower level (4 rows) under the kernels' 16 computed rows: the masked
    rows must not leak into GroupNorm's statistics or the next level."""
    cfg, params = tiny
    film = _film(cfg, params, [70, 3])
    fp = fused.prepare_params(params["unet"])
    x = jax.random.normal(jax.random.key(horizon), (3, horizon, 2))
    step = jax.jit(lambda x, i: fused.unet_eps(cfg.unet, fp, x, film, i, interpret=True))
    for row in (0, 1):
        got = np.asarray(step(x, jnp.array([row], jnp.int32)))
        want = np.asarray(_flax_eps(cfg, params, x, film, row))
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("stages", [1, 2])
def test_static_and_pipelined_chunk_loops_give_the_same_step(tiny, monkeypatch, stages):
    """``NUM_STAGES`` > 1 (the default) makes the input-channel chunks a loop, 1 a static chain
    of them (small chunks force several)."""
    cfg, params = tiny
    monkeypatch.setattr(fused, "NUM_STAGES", stages)
    monkeypatch.setattr(fused, "CHUNK_ELEMS", 256)
    assert fused._chunk(32, 16) == 16  # two chunks of the 32-channel level
    film = _film(cfg, params, [20])
    x = jax.random.normal(jax.random.key(2), (2, 16, 2))
    _assert_fused_equals_network(cfg, params, x, film, 0)


def test_split_convolutions_and_paths_per_program_give_the_same_step(monkeypatch):
    """``SPLIT_K``: the big convolutions as partial sums over input-channel slices (one kernel)
    and a second kernel for the sum, bias, GroupNorm, Mish, FiLM / residual. Levels of 32 and 64
    channels, so the skip concatenation (64 + 64 and 64 + 32 inputs) is split too; with
    ``PATHS_PER_PROGRAM`` 2 both paths share each program (split blocks and the rest). With
    ``SPLIT_FUSE`` each split block is one kernel (the last program of a tile finishes it):
    the same step (the same sums in the same order; XLA may round the interpreted kernels
    differently), and the counters it threads come back zero."""
    from dippest_jax import model as M

    cfg = M.make_config(width=16, blocks=(1, 1, 1, 1), down_dims=(32, 64), kernel_size=3,
                        step_embed_dim=16)  # fmt: skip
    params = M.init_params(cfg, jax.random.key(3))
    monkeypatch.setattr(fused, "SPLIT_K", 2)
    monkeypatch.setattr(fused, "SPLIT_MIN_TERMS", 96)
    monkeypatch.setattr(fused, "PATHS_PER_PROGRAM", 2)
    x64, x16 = jnp.zeros((1, 8, 64)), jnp.zeros((1, 8, 16))
    assert fused._splits([x64, x64], 3) == 2 and fused._splits([x16], 3) == 0
    film = _film(cfg, params, [20])
    x = jax.random.normal(jax.random.key(2), (2, 16, 2))
    two = _assert_fused_equals_network(cfg, params, x, film, 0)
    fp = fused.prepare_params(params["unet"])
    monkeypatch.setattr(fused, "SPLIT_FUSE", True)
    step = jax.jit(lambda x: fused.unet_eps(cfg.unet, fp, x, film, jnp.array([0]), interpret=True))
    one = np.asarray(step(x))  # one kernel a split block
    np.testing.assert_allclose(one, two, rtol=1e-6, atol=1e-6)
    cnt = fused.counters(2, cfg.unet)
    p = fp["up0_res0"]["block0"]  # the split skip concatenation: 64 + 64 channels in, 32 out
    r = fused.buffer_rows(8)
    ys = [jnp.ones((2, r, 64)), jnp.ones((2, r, 64))]
    block = jax.jit(lambda ys, cnt: fused._conv_block(
        ys, p, 8, 4, cnt, film=(film["up0_res0"], jnp.array([0])), interpret=True))  # fmt: skip
    y, cnt = block(ys, cnt)
    assert y.shape == (2, r, 32) and np.asarray(y).any() and not np.asarray(cnt).any()


def test_fused_step_equals_the_network_for_the_shipped_checkpoint():
    """The shipped (64, 128, 256) U-Net, kernel 5: the 2-channel input padded to 16, the
    512-channel skip concatenation read as two inputs, 8 rows at the lowest level."""
    from dippest_jax.planning.planner import load_planner

    planner = load_planner(None)
    cfg, params = planner.cfg, planner.params
    film = _film(cfg, params, [99, 40])
    x = jax.random.normal(jax.random.key(0), (2, 32, 2))
    _assert_fused_equals_network(cfg, params, x, film, 1, atol=2e-5)


def test_layout_round_trip_and_zero_rows():
    x = jnp.arange(2 * 8 * 3, dtype=jnp.float32).reshape(2, 8, 3) + 1
    buf = fused.to_layout(x, 16)
    assert buf.shape == (2, fused.buffer_rows(8), 16)
    np.testing.assert_array_equal(np.asarray(fused.from_layout(buf, 8))[..., :3], np.asarray(x))
    rest = np.asarray(buf).copy()
    rest[:, fused.HALO : fused.HALO + 8, :3] = 0
    assert not rest.any()  # everything but the valid rows and channels is zero
    assert fused._pow2_chunks(24) == [16, 8] and fused._pow2_chunks(1) == [1]
    assert sum(fused._pow2_chunks(37)) == 37


def test_pallas_needs_what_the_kernels_need(tiny):
    cfg, _ = tiny
    with pytest.raises(ValueError, match="horizon: conv_impl='pallas' needs a power of two"):
        make_sample_fn(cfg, SamplerConfig(horizon=24, conv_impl="pallas"))
    with pytest.raises(ValueError, match="hoist_film"):
        make_sample_fn(cfg, SamplerConfig(horizon=16, conv_impl="pallas", hoist_film=False))
    odd = cfg.replace(unet=cfg.unet.__class__(**{**cfg.unet.__dict__, "down_dims": (24, 48)}))
    with pytest.raises(ValueError, match="down_dims"):
        fused.check_config(odd.unet, 16)


def test_split_slices_halve_until_they_fit_and_launch_restores_the_knobs():
    """``SPLIT_K`` is halved for a block until every input splits into slices of >= 16
    channels; ``launch`` sets knobs from a spec, restores them, and names a bad spec."""
    c = lambda n: jnp.zeros((1, 8, n))
    with fused.launch("4:2048:2:8:1:64"):
        assert fused.SPLIT_K == 8 and fused.SPLIT_MIN_TERMS == 64
        assert fused._splits([c(256)], 5) == 8
        assert fused._splits([c(64)], 5) == 4  # 64 / 8 < 16
        assert fused._splits([c(128), c(32)], 5) == 2  # the 32-channel input limits it
        assert fused._splits([c(16)], 5) == 0
    with fused.launch("4:2048:2:8:1:1024"):
        assert fused._splits([c(64)], 5) == 0  # 320 terms < SPLIT_MIN_TERMS
    assert fused._splits([c(64)], 5) == 4  # the default SPLIT_MIN_TERMS (256) splits it
    before = [getattr(fused, k) for k in fused.LAUNCH_KNOBS]
    with fused.launch("8:4096"):
        assert (fused.NUM_WARPS, fused.CHUNK_ELEMS) == (8, 4096)
    assert [getattr(fused, k) for k in fused.LAUNCH_KNOBS] == before
    with fused.launch("4:2048:2:8:1:1024:1"):
        assert fused.SPLIT_FUSE is True
    assert fused.SPLIT_FUSE is False
    for bad in ("4:x", "0:2048", "1:2:3:4:5:6:7", "1:2:3:4:5:6:1:1", "4::2"):
        with pytest.raises(ValueError, match="spec: expected"):
            with fused.launch(bad):
                pass


def test_step_coefficients_give_the_schedulers_updates():
    """The tail kernel's update, A clip((x - Q eps) / P) + B x + C eps + D z with a row of
    ``step_coefficients``, is ``ddpm_step`` and ``ddim_step`` (eta 0 and 0.5) at every step."""
    from dippest_jax.diffusion.schedulers import ddim_step, ddpm_step, make_ddim, make_ddpm

    x, eps, z = jax.random.normal(jax.random.key(0), (3, 16, 2))
    for sched, ddpm, eta in ((make_ddpm(), True, 0.0), (make_ddim(), False, 0.0),
                             (make_ddim(), False, 0.5)):  # fmt: skip
        coef = fused.step_coefficients(sched, eta, ddpm)
        for i, t in enumerate(np.asarray(sched.timesteps)):
            p, q, a, b, c, d = (coef[i, j] for j in range(6))
            got = a * jnp.clip((x - q * eps) / p, -1, 1) + b * x + c * eps + d * z
            if ddpm:
                want = ddpm_step(sched, eps, t, x, z)
            else:
                want = ddim_step(sched, eps, t, x, eta, z if eta else None)
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-5)


def test_fused_tail_gives_the_same_paths(monkeypatch):
    """``FUSED_TAIL`` (the default): the final convolution, the scheduler's update (DDPM, with
    its noise) and the inpainting in one kernel a step give the paths of the network's XLA
    convolutions and update (as in ``test_sampler.py``'s speed knobs); so does the fused loop
    with the update in XLA kernels (``FUSED_TAIL = False``)."""
    from dippest_jax import model as M
    from dippest_jax.diffusion.sampler import sample

    cfg = M.make_config(
        width=16, blocks=(1, 1, 1, 1), down_dims=(16,), kernel_size=3, step_embed_dim=16
    )  # fmt: skip (one level: few kernels to interpret)
    params = M.init_params(cfg, jax.random.key(3))
    img = jax.random.uniform(jax.random.key(1), (1, *cfg.layout.image_size, 3))
    s, g = jnp.array([[-0.5, -0.4]]), jnp.array([[0.5, 0.6]])
    keys = jax.random.split(jax.random.key(7), 1)
    scfg = SamplerConfig("ddpm", 2, 16, 2, inpaint=True, conv_impl="xla")
    run = lambda sc: np.asarray(jax.jit(partial(sample, cfg, sc))(params, img, s, g, keys))
    want = run(scfg)
    for tail in (True, False):  # the default, and the update in XLA kernels
        monkeypatch.setattr(fused, "FUSED_TAIL", tail)
        got = run(scfg.replace(conv_impl="pallas"))
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(got[0, :, 0], np.broadcast_to(s, (2, 2)), atol=1e-6)  # pinned
        np.testing.assert_allclose(got[0, :, -1], np.broadcast_to(g, (2, 2)), atol=1e-6)
