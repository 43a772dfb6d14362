import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax.diffusion.sampler import SamplerConfig, make_sample_fn, sample
from tests.conftest import random_problem

pytestmark = pytest.mark.usefixtures("fast_compile")  # one compile a test: see conftest


def _inputs(rng, b):
    img, s, g, _, _ = random_problem(rng, b)
    return jnp.asarray(img), jnp.asarray(s), jnp.asarray(g)


@pytest.mark.parametrize(
    "scfg",
    [
        SamplerConfig("ddim", steps=3, horizon=16, num_samples=2),
        SamplerConfig("ddpm", steps=4, horizon=16, num_samples=3, inpaint=True),
    ],
)
def test_batched_equals_loop_of_single_calls(tiny, rng, scfg):
    cfg, params = tiny
    img, s, g = _inputs(rng, 3)
    keys = jax.random.split(jax.random.key(3), 3)
    fn = make_sample_fn(cfg, scfg)
    batched = np.asarray(fn(params, img, s, g, keys))
    assert batched.shape == (3, scfg.num_samples, 16, 2)
    for i in range(3):
        single = np.asarray(fn(params, img[i : i + 1], s[i : i + 1], g[i : i + 1], keys[i : i + 1]))
        np.testing.assert_allclose(batched[i], single[0], rtol=1e-5, atol=1e-5)


def test_determinism_and_independent_noise(tiny, rng):
    cfg, params = tiny
    img, s, g = _inputs(rng, 2)
    # the same problem twice in a batch, with different keys
    img, s, g = (jnp.concatenate([a[:1], a[:1]]) for a in (img, s, g))
    fn = make_sample_fn(cfg, SamplerConfig("ddpm", steps=5, horizon=16, num_samples=2))
    keys = jax.random.split(jax.random.key(0), 2)
    a = np.asarray(fn(params, img, s, g, keys))
    b = np.asarray(fn(params, img, s, g, keys))
    np.testing.assert_array_equal(a, b)  # same key -> identical output
    assert np.abs(a[0] - a[1]).mean() > 0.1  # other problem's key -> other noise
    assert np.abs(a[0, 0] - a[0, 1]).mean() > 0.1  # samples of one problem differ
    c = np.asarray(fn(params, img, s, g, jax.random.split(jax.random.key(1), 2)))
    assert np.abs(a - c).mean() > 0.1


def test_inpainting_pins_endpoints(tiny, rng):
    cfg, params = tiny
    img, s, g = _inputs(rng, 2)
    out = sample(
        cfg,
        SamplerConfig("ddim", 4, 16, 2, inpaint=True),
        params,
        img,
        s,
        g,
        jax.random.split(jax.random.key(0), 2),
    )
    np.testing.assert_array_equal(np.asarray(out[:, :, 0]), np.repeat(np.asarray(s)[:, None], 2, 1))
    np.testing.assert_array_equal(
        np.asarray(out[:, :, -1]), np.repeat(np.asarray(g)[:, None], 2, 1)
    )
    assert np.all(np.abs(np.asarray(out)) <= 1.0 + 1e-6)  # DDIM-eta-0 final x = clipped x0


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(horizon=20), "horizon: expected a positive multiple of 8"),
        (dict(steps=0), "steps"),
        (dict(scheduler="euler"), "scheduler"),
        (dict(num_samples=0), "num_samples"),
    ],
)
def test_bad_sampler_config(tiny, change, message):
    cfg, _ = tiny
    with pytest.raises(ValueError, match=message):
        make_sample_fn(cfg, SamplerConfig(horizon=16).replace(**change))


def test_bad_inputs_are_caught_outside_jit(tiny, rng):
    cfg, params = tiny
    img, s, g = _inputs(rng, 2)
    keys = jax.random.split(jax.random.key(0), 2)
    fn = make_sample_fn(cfg, SamplerConfig(horizon=16, steps=2))
    with pytest.raises(ValueError, match=r"images: values must lie in \[0.0, 1.0\]"):
        fn(params, img * 255, s, g, keys)
    with pytest.raises(ValueError, match="starts: contains NaN"):
        fn(params, img, s.at[0, 0].set(jnp.nan), g, keys)
    with pytest.raises(ValueError, match="goals: expected rank 2"):
        fn(params, img, s, g[0], keys)
    with pytest.raises(ValueError, match="images: expected rank 4"):
        fn(params, img[0], s, g, keys)
    with pytest.raises(ValueError, match="batch sizes differ"):
        fn(params, img, s, g, keys[:1])


@pytest.mark.parametrize("scheduler", ["ddim", "ddpm"])
def test_speed_knobs_keep_the_result(tiny, rng, scheduler):
    """Hoisting FiLM out of the loop, computing convolutions as GEMMs and the fused Pallas step
    change no output."""
    cfg, params = tiny
    img, s, g = _inputs(rng, 2)
    keys = jax.random.split(jax.random.key(5), 2)
    base = SamplerConfig(scheduler, steps=4, horizon=16, num_samples=2, hoist_film=False)
    ref = np.asarray(sample(cfg, base, params, img, s, g, keys))
    knobs = [
        dict(hoist_film=True, conv_impl="xla"),
        dict(hoist_film=True, conv_impl="matmul"),
        dict(hoist_film=False, conv_impl="matmul"),
        dict(hoist_film=True, conv_impl="matmul", upsample_impl="matmul"),
        dict(hoist_film=True, conv_impl="xla", fast_norm=True),
    ]
    if scheduler == "ddim":  # the update is shared; Pallas' interpreter off the GPU is slow
        knobs.append(dict(hoist_film=True, conv_impl="pallas"))
    for k in knobs:
        out = np.asarray(sample(cfg, base.replace(**k), params, img, s, g, keys))
        np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4, err_msg=str(k))
    with pytest.raises(ValueError, match="conv_impl"):
        make_sample_fn(cfg, base.replace(conv_impl="fft"))
    with pytest.raises(ValueError, match="upsample_impl"):
        make_sample_fn(cfg, base.replace(upsample_impl="fft"))


def test_gemm_upsample_equals_the_transposed_convolution(rng):
    """torch ConvTranspose1d(k=4, s=2, p=1) as one GEMM equals XLA's dilated convolution."""
    from dippest_jax.model.networks import ConvTranspose1d

    x = jnp.asarray(rng.normal(size=(2, 8, 6)).astype(np.float32))
    mod = ConvTranspose1d(5)
    p = mod.init(jax.random.key(1), x)
    ref = np.asarray(mod.apply(p, x))
    out = np.asarray(ConvTranspose1d(5, impl="matmul").apply(p, x))
    assert out.shape == (2, 16, 5)
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5)


def test_bfloat16_loop_reads_precast_kernels_with_the_same_result(tiny, rng, monkeypatch):
    """In bf16 the loop's kernels are cast once before it; the layers would cast them anyway."""
    import dataclasses

    import dippest_jax.diffusion.sampler as S

    cfg, params = tiny
    cfg = dataclasses.replace(cfg, compute_dtype="bfloat16")
    cast = S._loop_params(cfg, params)
    kernels = [a for a in jax.tree.leaves(cast["unet"]) if a.ndim >= 2]
    assert kernels and all(a.dtype == jnp.bfloat16 for a in kernels)
    assert all(a.dtype == jnp.float32 for a in jax.tree.leaves(cast["unet"]) if a.ndim == 1)
    img, s, g = _inputs(rng, 2)
    keys = jax.random.split(jax.random.key(2), 2)
    scfg = SamplerConfig("ddim", steps=3, horizon=16)
    out = np.asarray(sample(cfg, scfg, params, img, s, g, keys))
    monkeypatch.setattr(S, "_loop_params", lambda c, p: p)
    ref = np.asarray(sample(cfg, scfg, params, img, s, g, keys))
    np.testing.assert_array_equal(out, ref)


def test_conv_impl_auto_resolves_per_backend(tiny, rng):
    from dippest_jax.diffusion.sampler import resolve_conv_impl

    assert SamplerConfig().conv_impl == "auto"
    want = "matmul" if jax.default_backend() == "gpu" else "xla"
    assert resolve_conv_impl("auto") == want
    assert resolve_conv_impl("xla") == "xla" and resolve_conv_impl("matmul") == "matmul"
    cfg, params = tiny
    img, s, g = _inputs(rng, 1)
    keys = jax.random.split(jax.random.key(3), 1)
    base = SamplerConfig("ddim", steps=2, horizon=16)
    auto = sample(cfg, base, params, img, s, g, keys)
    explicit = sample(cfg, base.replace(conv_impl=want), params, img, s, g, keys)
    np.testing.assert_array_equal(np.asarray(auto), np.asarray(explicit))


def test_conv_impl_auto_on_gpu_depends_on_the_call_size(monkeypatch):
    import dippest_jax.diffusion.sampler as S
    from dippest_jax.diffusion.sampler import (
        AUTO_MATMUL_MAX_ROWS,
        AUTO_PALLAS_MAX_ROWS,
        pallas_ok,
        resolve_conv_impl,
    )
    from dippest_jax.model import make_config
    from dippest_jax.planning.dippest import DiPPeSTConfig, batch_conv_impl

    monkeypatch.setattr(S.jax, "default_backend", lambda: "gpu")
    assert resolve_conv_impl("auto") == "matmul"
    assert resolve_conv_impl("auto", 64) == "matmul"
    assert resolve_conv_impl("auto", AUTO_MATMUL_MAX_ROWS) == "matmul"
    assert resolve_conv_impl("auto", AUTO_MATMUL_MAX_ROWS + 1) == "xla"
    assert resolve_conv_impl("matmul", 10**9) == "matmul"
    # the fused step for small calls that can take it
    assert resolve_conv_impl("auto", AUTO_PALLAS_MAX_ROWS, pallas_ok=True) == "pallas"
    assert resolve_conv_impl("auto", AUTO_PALLAS_MAX_ROWS + 1, pallas_ok=True) == "matmul"
    assert resolve_conv_impl("auto", None, pallas_ok=True) == "matmul"
    assert resolve_conv_impl("xla", 64, pallas_ok=True) == "xla"
    mcfg = make_config(width=32, down_dims=(64, 128, 256), step_embed_dim=64)  # the shipped size
    assert pallas_ok(mcfg, 64) and pallas_ok(mcfg, (32, 64, 128))
    assert not pallas_ok(mcfg, 192) and not pallas_ok(mcfg, (64, 96))  # not powers of two
    assert not pallas_ok(mcfg, 64, hoist_film=False)
    assert not pallas_ok(make_config(), 64)  # the paper's (256, 512, 1024): not measured
    # DiPPeST's batched functions count the whole batch: 4 candidates of 128 points per env,
    # and take the fused step only where every bucket (or the global horizon) can
    dcfg = DiPPeSTConfig(model=mcfg)
    assert batch_conv_impl(dcfg, 1, dcfg.horizon_buckets) == "pallas"
    assert batch_conv_impl(dcfg, 1, dcfg.global_horizon) == "pallas"  # 128
    assert batch_conv_impl(dcfg, 1, (64, 96)) == "matmul"  # 96: not a power of two
    assert batch_conv_impl(dcfg, 2, dcfg.horizon_buckets) == "matmul"
    assert batch_conv_impl(dcfg, 1024, 128) == "xla"
    assert batch_conv_impl(DiPPeSTConfig(mcfg, conv_impl="matmul"), 1024, 128) == "matmul"
    assert batch_conv_impl(DiPPeSTConfig(make_config()), 1, (32, 64, 128)) == "matmul"
    monkeypatch.setattr(S.jax, "default_backend", lambda: "cpu")
    assert resolve_conv_impl("auto", 64) == "xla"
