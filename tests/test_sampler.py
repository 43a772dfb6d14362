import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax.diffusion.sampler import SamplerConfig, make_sample_fn, sample
from dippest_jax.exec import ExecConfig, KernelConfig
from tests.helpers import random_problem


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


@pytest.mark.slow  # the fused step: test_fused.py; GEMM convolutions: the cache-key test below
@pytest.mark.parametrize("scheduler", ["ddim", "ddpm"])
def test_execution_choices_keep_the_result(tiny, rng, scheduler):
    """Hoisting FiLM out of the loop, computing convolutions as GEMMs and the fused Pallas step
    (with and without its fused tail) change no output."""
    cfg, params = tiny
    img, s, g = _inputs(rng, 2)
    keys = jax.random.split(jax.random.key(5), 2)
    base = SamplerConfig(scheduler, steps=4, horizon=16, num_samples=2)
    ex = lambda **k: base.replace(exec=ExecConfig(**k))
    ref = np.asarray(sample(cfg, ex(hoist_film=False, conv="xla"), params, img, s, g, keys))
    knobs = [
        dict(hoist_film=True, conv="xla"),
        dict(hoist_film=True, conv="matmul"),
        dict(hoist_film=False, conv="matmul"),
        dict(conv="xla", encoder_conv="matmul", unroll=2),
    ]
    if scheduler == "ddim":  # the update is shared; Pallas' interpreter off the GPU is slow
        knobs.append(dict(conv="pallas"))
        knobs.append(dict(conv="pallas", kernels=KernelConfig(fused_tail=False)))
    for k in knobs:
        out = np.asarray(sample(cfg, ex(**k), params, img, s, g, keys))
        np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4, err_msg=str(k))
    with pytest.raises(ValueError, match="exec.conv"):
        ExecConfig(conv="fft")
    with pytest.raises(ValueError, match="hoist_film"):
        ExecConfig(conv="pallas", hoist_film=False)
    with pytest.raises(TypeError, match="exec"):
        make_sample_fn(cfg, base.replace(exec="xla"))


def test_an_execution_choice_is_part_of_the_compiled_functions_key(tiny, rng):
    """Planner.plan caches one compiled function per sampler config, exec included: changing an
    execution choice compiles another function (nothing is read from module state)."""
    from dippest_jax.planning.planner import Planner

    cfg, params = tiny
    planner = Planner(cfg, params, "tiny", (16,))
    img = (rng.random((1, 32, 32, 3)) * 255).astype(np.uint8)
    s, g = np.float32([[2, 2]]), np.float32([[28, 28]])
    kw = dict(steps=2, horizon=16)
    a = planner.plan(img, s, g, jax.random.key(0), exec=ExecConfig(conv="xla"), **kw)
    b = planner.plan(img, s, g, jax.random.key(0), exec=ExecConfig(conv="matmul"), **kw)
    planner.plan(img, s, g, jax.random.key(0), exec=ExecConfig(conv="xla"), **kw)
    execs = sorted(k[0].exec.conv for k in planner._cache)
    assert execs == ["matmul", "xla"]
    np.testing.assert_allclose(np.asarray(a.paths), np.asarray(b.paths), atol=1e-4)


@pytest.mark.slow  # the bf16 form of the loop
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


def test_exec_auto_resolves_per_backend(tiny, rng):
    assert SamplerConfig().exec == ExecConfig() and ExecConfig().conv == "auto"
    gpu = jax.default_backend() == "gpu"
    want = "matmul" if gpu else "xla"
    assert ExecConfig().resolve().conv == want
    assert ExecConfig(conv="matmul").resolve().conv == "matmul"
    cfg, params = tiny
    img, s, g = _inputs(rng, 1)
    keys = jax.random.split(jax.random.key(3), 1)
    base = SamplerConfig("ddim", steps=2, horizon=16)
    auto = sample(cfg, base, params, img, s, g, keys)
    explicit = sample(cfg, base.replace(exec=ExecConfig().resolve()), params, img, s, g, keys)
    np.testing.assert_array_equal(np.asarray(auto), np.asarray(explicit))


def test_exec_auto_on_gpu_depends_on_the_call_size():
    from dippest_jax.diffusion.sampler import pallas_ok
    from dippest_jax.exec import (
        AUTO_BAND_IMPL,
        AUTO_MATMUL_MAX_ROWS,
        AUTO_PALLAS_MAX_ROWS,
        AUTO_WAVE_CHECK,
    )
    from dippest_jax.model import make_config
    from dippest_jax.planning.dippest import DiPPeSTConfig, batch_exec

    conv = lambda rows=None, ok=False, ex=None: (
        (ex or ExecConfig()).resolve(rows, 1, ok, "gpu").conv
    )
    assert conv() == "matmul" and conv(64) == "matmul"
    assert conv(AUTO_MATMUL_MAX_ROWS) == "matmul"
    assert conv(AUTO_MATMUL_MAX_ROWS + 1) == "xla"
    assert conv(10**9, ex=ExecConfig(conv="matmul")) == "matmul"
    # the fused step for small calls that can take it
    assert conv(AUTO_PALLAS_MAX_ROWS, True) == "pallas"
    assert conv(AUTO_PALLAS_MAX_ROWS + 1, True) == "matmul"
    assert conv(None, True) == "matmul"
    assert conv(64, True, ExecConfig(conv="xla")) == "xla"
    gpu = ExecConfig().resolve(64, 1, False, "gpu")
    assert (gpu.encoder_conv, gpu.tracker, gpu.band_unroll) == ("matmul", "pallas", 16)
    assert ExecConfig().resolve(64, 2, False, "gpu").encoder_conv == "xla"
    cpu = ExecConfig().resolve(64, 1, True, "cpu")
    assert (cpu.conv, cpu.encoder_conv, cpu.tracker, cpu.band_unroll) == ("xla", "xla", "jax", 1)
    assert (cpu.wave_check, cpu.band_impl) == (AUTO_WAVE_CHECK, "xla")
    assert (gpu.wave_check, gpu.band_impl) == (AUTO_WAVE_CHECK, AUTO_BAND_IMPL)
    assert ExecConfig(band_unroll=4).resolve(64, 1, False, "gpu").band_unroll == 4
    assert ExecConfig(wave_check=0, band_impl="pallas").resolve(64, 1, False, "cpu").resolved
    with pytest.raises(ValueError, match="exec.band_unroll"):
        ExecConfig(band_unroll=0)
    with pytest.raises(ValueError, match="exec.wave_check"):
        ExecConfig(wave_check=-1)
    with pytest.raises(ValueError, match="exec.band_impl"):
        ExecConfig(band_impl="cuda")
    mcfg = make_config(width=32, down_dims=(64, 128, 256), step_embed_dim=64)  # the shipped size
    assert pallas_ok(mcfg, 64) and pallas_ok(mcfg, (32, 64, 128))
    assert not pallas_ok(mcfg, 192) and not pallas_ok(mcfg, (64, 96))  # not powers of two
    assert not pallas_ok(mcfg, 64, hoist_film=False)
    assert not pallas_ok(make_config(), 64)  # the paper's (256, 512, 1024): not measured
    # DiPPeST's batched functions count the whole batch: 4 candidates of 128 points per env,
    # and take the fused step only where every bucket (or the global horizon) can
    dcfg = DiPPeSTConfig(model=mcfg)
    on_gpu = lambda d, n, h: batch_exec(d, n, h, "gpu").conv
    assert on_gpu(dcfg, 1, dcfg.horizon_buckets) == "pallas"
    assert on_gpu(dcfg, 1, dcfg.global_horizon) == "pallas"  # 128
    assert on_gpu(dcfg, 1, (64, 96)) == "matmul"  # 96: not a power of two
    assert on_gpu(dcfg, 2, dcfg.horizon_buckets) == "matmul"
    assert on_gpu(dcfg, 1024, 128) == "xla"
    assert on_gpu(DiPPeSTConfig(mcfg, exec=ExecConfig(conv="matmul")), 1024, 128) == "matmul"
    assert on_gpu(DiPPeSTConfig(make_config()), 1, (32, 64, 128)) == "matmul"
    assert batch_exec(dcfg, 1, 64, "cpu").conv == "xla"
