"""The fused Pallas U-Net step (``ExecConfig(conv="pallas")``, run here in Pallas' interpreter)
against the flax network, and its layout helpers."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax.diffusion.sampler import SamplerConfig, make_sample_fn
from dippest_jax.exec import ExecConfig, KernelConfig
from dippest_jax.model import film_table, fused, predict_noise_from_film


def _film(cfg, params, steps):
    ts = jnp.asarray(steps, jnp.int32)
    cond = jax.random.normal(jax.random.key(1), (1, cfg.unet.global_cond_dim))
    return film_table(cfg, params, ts, jnp.broadcast_to(cond, (ts.shape[0], cond.shape[1])))


def _flax_eps(cfg, params, x, film, row):
    def eps(params, x, film):  # jitted: run op by op it takes longer than compiling
        f = {k: jnp.broadcast_to(v[row], (x.shape[0], v.shape[1])) for k, v in film.items()}
        return predict_noise_from_film(cfg, params, x, f, "xla")

    return jax.jit(eps)(params, x, film)


def _assert_fused_equals_network(cfg, params, x, film, row, atol=1e-5, kc=None):
    """The fused step (Pallas' interpreter) at FiLM row ``row`` equals the flax network."""
    fp = fused.prepare_params(params["unet"])
    kc = kc or KernelConfig()
    step = jax.jit(
        lambda x: fused.unet_eps(
            cfg.unet, fp, x, film, jnp.array([row]), interpret=True, kernels=kc
        )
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


@pytest.mark.parametrize("stages", [pytest.param(1, marks=pytest.mark.slow), 2])
def test_static_and_pipelined_chunk_loops_give_the_same_step(tiny, stages):
    """``num_stages`` > 1 (the default) makes the input-channel chunks a loop, 1 a static chain
    of them (small chunks force several)."""
    cfg, params = tiny
    kc = KernelConfig(num_stages=stages, chunk_elems=256)
    assert fused._chunk(32, 16, kc.chunk_elems) == 16  # two chunks of the 32-channel level
    film = _film(cfg, params, [20])
    x = jax.random.normal(jax.random.key(2), (2, 16, 2))
    _assert_fused_equals_network(cfg, params, x, film, 0, kc=kc)


@pytest.mark.slow  # a launch option of the step test_fused_step_equals_the_network checks
def test_split_convolutions_give_the_same_step():
    """``split_k``: the big convolutions as partial sums over input-channel slices (one kernel)
    and a second kernel for the sum, bias, GroupNorm, Mish, FiLM / residual. Levels of 32 and 64
    channels, so the skip concatenation (64 + 64 and 64 + 32 inputs) is split too."""
    from dippest_jax import model as M

    cfg = M.make_config(width=16, blocks=(1, 1, 1, 1), down_dims=(32, 64), kernel_size=3,
                        step_embed_dim=16)  # fmt: skip
    params = M.init_params(cfg, jax.random.key(3))
    kc = KernelConfig(split_k=2, split_min_terms=96)
    x64, x16 = jnp.zeros((1, 8, 64)), jnp.zeros((1, 8, 16))
    assert fused._splits([x64, x64], 3, kc) == 2 and fused._splits([x16], 3, kc) == 0
    film = _film(cfg, params, [20])
    x = jax.random.normal(jax.random.key(2), (2, 16, 2))
    split = _assert_fused_equals_network(cfg, params, x, film, 0, kc=kc)
    whole = _assert_fused_equals_network(cfg, params, x, film, 0, kc=KernelConfig(split_k=1))
    np.testing.assert_allclose(split, whole, rtol=1e-5, atol=1e-5)


@pytest.mark.slow  # test_fused_step_equals_the_network at the shipped paper size
def test_fused_step_equals_the_network_for_the_shipped_paper_size_checkpoint():
    """The shipped paper-design (64, 128, 256) U-Net of ``checkpoints/dipper_bw``, kernel 5: the
    2-channel input padded to 16, the 512-channel skip concatenation read as two inputs, 8 rows
    at the lowest level."""
    from dippest_jax.planning.planner import REPO_ROOT, load_planner

    planner = load_planner(REPO_ROOT / "checkpoints" / "dipper_bw")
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
    with pytest.raises(ValueError, match="horizon: conv='pallas' needs a power of two"):
        make_sample_fn(cfg, SamplerConfig(horizon=24, exec=ExecConfig(conv="pallas")))
    with pytest.raises(ValueError, match="hoist_film"):
        ExecConfig(conv="pallas", hoist_film=False)
    odd = cfg.replace(unet=cfg.unet.__class__(**{**cfg.unet.__dict__, "down_dims": (24, 48)}))
    with pytest.raises(ValueError, match="down_dims"):
        fused.check_config(odd.unet, 16)


def test_split_slices_halve_until_they_fit_and_kernel_configs_parse():
    """``split_k`` is halved for a block until every input splits into slices of >= 16
    channels; a launch spec parses into a KernelConfig and a bad one is named."""
    c = lambda n: jnp.zeros((1, 8, n))
    kc = KernelConfig.parse("4:2048:2:8:64")
    assert (kc.split_k, kc.split_min_terms) == (8, 64)
    assert fused._splits([c(256)], 5, kc) == 8
    assert fused._splits([c(64)], 5, kc) == 4  # 64 / 8 < 16
    assert fused._splits([c(128), c(32)], 5, kc) == 2  # the 32-channel input limits it
    assert fused._splits([c(16)], 5, kc) == 0
    assert fused._splits([c(64)], 5, KernelConfig.parse("4:2048:2:8:1024")) == 0  # 320 < 1024
    assert fused._splits([c(64)], 5, KernelConfig()) == 4  # the default 256 terms split it
    assert KernelConfig.parse("8:4096") == KernelConfig(num_warps=8, chunk_elems=4096)
    assert KernelConfig.parse(None) == KernelConfig()
    for bad in ("4:x", "1:2:3:4:5:6", "4::2"):
        with pytest.raises(ValueError, match="kernels: expected"):
            KernelConfig.parse(bad)
    with pytest.raises(ValueError, match="kernels.num_warps"):
        KernelConfig.parse("0:2048")


def test_the_coefficient_table_gives_the_schedulers_updates():
    """The tail kernel's update, A clip((x - Q eps) / P) + B x + C eps + D z with a row of the
    scheduler's ``coefficient_table``, is ``ddpm_step`` and ``ddim_step`` (eta 0 and 0.5) at
    every step."""
    from dippest_jax.diffusion.schedulers import (
        coefficient_table,
        ddim_step,
        ddpm_step,
        make_ddim,
        make_ddpm,
    )

    x, eps, z = jax.random.normal(jax.random.key(0), (3, 16, 2))
    for sched, kind, eta in ((make_ddpm(), "ddpm", 0.0), (make_ddim(), "ddim", 0.0),
                             (make_ddim(), "ddim", 0.5)):  # fmt: skip
        coef = coefficient_table(sched, kind, eta)
        assert coef.shape == (sched.timesteps.shape[0], 6)
        for i, t in enumerate(np.asarray(sched.timesteps)):
            p, q, a, b, c, d = (coef[i, j] for j in range(6))
            got = a * jnp.clip((x - q * eps) / p, -1, 1) + b * x + c * eps + d * z
            if kind == "ddpm":
                want = ddpm_step(sched, eps, t, x, z)
            else:
                want = ddim_step(sched, eps, t, x, eta, z if eta else None)
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-5)


@pytest.mark.slow  # a launch option of the fused step
def test_fused_tail_gives_the_same_paths():
    """``KernelConfig.fused_tail`` (the default): the final convolution, the scheduler's update
    (DDPM, with its noise) and the inpainting in one kernel a step give the paths of the
    network's XLA convolutions and update (as in ``test_sampler.py``'s execution choices); so
    does the fused loop with the update in XLA kernels (``fused_tail=False``)."""
    from dippest_jax import model as M
    from dippest_jax.diffusion.sampler import sample

    cfg = M.make_config(
        width=16, blocks=(1, 1, 1, 1), down_dims=(16,), kernel_size=3, step_embed_dim=16
    )  # fmt: skip (one level: few kernels to interpret)
    params = M.init_params(cfg, jax.random.key(3))
    img = jax.random.uniform(jax.random.key(1), (1, *cfg.layout.image_size, 3))
    s, g = jnp.array([[-0.5, -0.4]]), jnp.array([[0.5, 0.6]])
    keys = jax.random.split(jax.random.key(7), 1)
    scfg = SamplerConfig("ddpm", 2, 16, 2, inpaint=True, exec=ExecConfig(conv="xla"))
    run = lambda sc: np.asarray(jax.jit(partial(sample, cfg, sc))(params, img, s, g, keys))
    want = run(scfg)
    for tail in (True, False):  # the default, and the update in XLA kernels
        ex = ExecConfig(conv="pallas", kernels=KernelConfig(fused_tail=tail))
        got = run(scfg.replace(exec=ex))
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(got[0, :, 0], np.broadcast_to(s, (2, 2)), atol=1e-6)  # pinned
        np.testing.assert_allclose(got[0, :, -1], np.broadcast_to(g, (2, 2)), atol=1e-6)


def _pallas_calls(jaxpr) -> int:
    total = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "pallas_call":
            total += 1
            continue
        for v in eqn.params.values():
            for sub in v if isinstance(v, list | tuple) else (v,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    total += _pallas_calls(inner)
    return total


@pytest.mark.parametrize(
    ("dims", "kc", "want"),
    [
        ((64, 128, 256), KernelConfig(), 54),
        ((64, 128, 256), KernelConfig(split_min_terms=1024), 39),
        ((256,), KernelConfig(), 18),
    ],
)
def test_the_fused_step_launches_the_kernels_the_docs_count(dims, kc, want):
    """One step of the sampler's fused loop (``fused.denoise_step``: the U-Net, then the tail
    kernel) for the shipped (64, 128, 256) network launches 54 Pallas kernels (39 when only the
    convolutions of >= 1,024 terms are split), a one-level network 18: counted in the jaxpr of
    the step, so no GPU is needed. The counts follow the U-Net's block plan and the kernel
    config, not module state."""
    from dippest_jax import model as M

    cfg = M.make_config(width=32, down_dims=dims, kernel_size=5, step_embed_dim=64)
    params = jax.eval_shape(lambda: M.init_params(cfg, jax.random.key(0)))
    params = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), params)
    fp = fused.prepare_params(params["unet"])
    film = {n: jnp.zeros((1, 2 * f)) for n, f in M.networks.unet_blocks(cfg.unet)}
    t, n = 64, 4
    xb = fused.to_layout(jnp.zeros((n, t, 2)), fused.IN_PAD)
    args = (film, jnp.zeros((1,), jnp.int32), jnp.zeros((1, 6)), jnp.zeros((n, 2, fused.IN_PAD)))

    def step(xb):
        return fused.denoise_step(cfg.unet, fp, xb, t, *args, interpret=False, kernels=kc)

    assert _pallas_calls(jax.make_jaxpr(step)(xb).jaxpr) == want


@pytest.mark.slow  # the fused step with local features (GPU only)
def test_the_fused_step_reads_local_map_features():
    """A network with local map features (``LocalConfig``): the fused step, given the features
    at the waypoints as the first block's second input, equals the flax network; sampling with
    the fused loop (with its tail kernel) gives the XLA convolutions' paths."""
    from dippest_jax import model as M
    from dippest_jax.diffusion.sampler import sample

    cfg = M.make_config(
        width=16,
        blocks=(1, 1, 1, 1),
        down_dims=(16,),
        kernel_size=3,
        step_embed_dim=16,
        local=dict(channels=16),
        layout=M.LayoutConfig(image_size=(32, 32)),
    )  # fmt: skip (one level: few kernels to interpret)
    params = M.init_params(cfg, jax.random.key(4))
    img = jax.random.uniform(jax.random.key(1), (1, 32, 32, 3))
    s, g = jnp.array([[-0.5, -0.4]]), jnp.array([[0.5, 0.6]])
    cond, local_map = M.encode_problem(cfg, params, img, s, g)
    film = M.film_table(cfg, params, jnp.array([70, 3]), jnp.broadcast_to(cond, (2, cond.shape[1])))
    x = jax.random.normal(jax.random.key(2), (3, 16, 2))
    loc = M.local_features(cfg, jnp.broadcast_to(local_map, (3, *local_map.shape[1:])), x)
    fp = fused.prepare_params(params["unet"])
    got = jax.jit(
        lambda x, loc: fused.unet_eps(
            cfg.unet, fp, x, film, jnp.array([1]), local=loc, interpret=True
        )
    )(x, loc)
    f = {k: jnp.broadcast_to(v[1], (3, v.shape[1])) for k, v in film.items()}
    want = jax.jit(lambda x, loc: predict_noise_from_film(cfg, params, x, f, "xla", loc))(x, loc)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="local"):
        fused.unet_eps(cfg.unet, fp, x, film, jnp.array([1]), interpret=True)

    keys = jax.random.split(jax.random.key(7), 1)
    scfg = SamplerConfig("ddpm", 2, 16, 2, inpaint=True, exec=ExecConfig(conv="xla"))
    run = lambda sc: np.asarray(jax.jit(partial(sample, cfg, sc))(params, img, s, g, keys))
    want = run(scfg)
    got = run(scfg.replace(exec=ExecConfig(conv="pallas")))  # with the fused tail: the default
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
