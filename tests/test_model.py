import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax import model as M
from tests.helpers import random_problem


def test_shapes_and_cond_layout(tiny, rng):
    cfg, params = tiny
    img, s, g, x, k = (jnp.asarray(a) for a in random_problem(rng, 2))
    eps = M.predict_noise(cfg, params, img, s, g, x, k)
    assert eps.shape == x.shape and eps.dtype == jnp.float32
    cond = M.global_cond(cfg, params, img, s, g)
    feat = M.encode_image(cfg, params, img)
    assert cond.shape == (2, cfg.encoder.out_dim + 4)
    np.testing.assert_array_equal(np.asarray(cond[:, -4:-2]), np.asarray(s))
    np.testing.assert_array_equal(np.asarray(cond[:, -2:]), np.asarray(g))
    np.testing.assert_array_equal(np.asarray(cond[:, :-4]), np.asarray(feat))


def test_encoder_gemm_convolutions_equal_xla(tiny, rng):
    """encode_image's GEMM convolutions (conv_impl="matmul") give the same features from the
    same parameters; a bad conv_impl is named."""
    cfg, params = tiny
    img = jnp.asarray(random_problem(rng, 2)[0])
    ref = np.asarray(M.encode_image(cfg, params, img))
    for impl in ("matmul",):
        got = np.asarray(M.encode_image(cfg, params, img, impl))
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="conv_impl"):
        M.encode_image(cfg, params, img, "cudnn")


def test_batched_equals_single(tiny, rng):
    cfg, params = tiny
    args = [jnp.asarray(a) for a in random_problem(rng, 3)]
    full = M.predict_noise(cfg, params, *args)
    for i in range(3):
        one = M.predict_noise(cfg, params, *(a[i : i + 1] for a in args))
        np.testing.assert_allclose(np.asarray(full[i]), np.asarray(one[0]), rtol=1e-5, atol=1e-6)


def test_pixel_frame_mapping():
    cfg = M.tiny_config()
    # n = 2 p / (size - 1) - 1 with size 100: p = 0 -> -1, 99 -> 1, 49.5 -> 0, 33 -> -1/3
    n = M.pixels_to_net(cfg, jnp.array([[0.0, 99.0], [49.5, 33.0]]))
    np.testing.assert_allclose(np.asarray(n), [[-1, 1], [0, -1 / 3]], atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(M.net_to_pixels(cfg, n)), [[0, 99], [49.5, 33]], atol=1e-4
    )
    yx = cfg.replace(layout=cfg.layout.__class__(coord_order="yx", coord_norm="01"))
    np.testing.assert_allclose(np.asarray(M.pixels_to_net(yx, jnp.array([99.0, 0.0]))), [0, 1])


@pytest.mark.slow  # the bf16 option
def test_bf16_compute_is_close(tiny, rng):
    cfg, params = tiny
    args = [jnp.asarray(a) for a in random_problem(rng, 2)]
    a = M.predict_noise(cfg, params, *args)
    b = M.predict_noise(cfg.replace(compute_dtype="bfloat16"), params, *args)
    rel = float(jnp.linalg.norm(a - b) / jnp.linalg.norm(a))
    assert 0 < rel < 5e-2


def test_bad_input_messages(tiny, rng):
    cfg, params = tiny
    img, s, g, x, k = (jnp.asarray(a) for a in random_problem(rng, 2))
    with pytest.raises(ValueError, match="image: values must lie in"):
        M.predict_noise(cfg, params, img * 2, s, g, x, k)
    with pytest.raises(ValueError, match="x_t: horizon T=9 must be a multiple of 2"):
        M.predict_noise(cfg, params, img, s, g, x[:, :9], k)
    with pytest.raises(ValueError, match="k: expected an integer array"):
        M.predict_noise(cfg, params, img, s, g, x, k.astype(jnp.float32))
    with pytest.raises(ValueError, match="k: values must lie in"):
        M.predict_noise(cfg, params, img, s, g, x, k.at[0].set(-1))
    with pytest.raises(ValueError, match=r"image: expected rank 4 \[\*, 100, 100, 3\]"):
        M.predict_noise(cfg, params, img[0], s, g, x, k)
    with pytest.raises(ValueError, match="x_t: contains NaN"):
        M.predict_noise(cfg, params, img, s, g, x.at[0, 0, 0].set(jnp.nan), k)
    with pytest.raises(ValueError, match="global_cond_dim"):
        M.ModelConfig(encoder=cfg.encoder, unet=cfg.unet.__class__(global_cond_dim=7))


def test_init_is_seeded():
    cfg = M.tiny_config()
    a = M.init_params(cfg, jax.random.key(5))
    b = M.init_params(cfg, jax.random.key(5))
    jax.tree.map(lambda u, v: np.testing.assert_array_equal(np.asarray(u), np.asarray(v)), a, b)


@pytest.mark.slow  # an encoder option no shipped network uses
def test_flatten_pool_keeps_where_and_round_trips(tmp_path):
    from dippest_jax.io import checkpoint

    kw = dict(width=16, blocks=(1, 1, 1, 1), down_dims=(16, 32), kernel_size=3, step_embed_dim=16)
    cfg = M.make_config(**kw, pool="flatten", pool_dim=24)
    assert cfg.encoder.out_dim == 24 and cfg.unet.global_cond_dim == 28
    params = M.init_params(cfg, jax.random.key(0))
    # 100 px -> 4 x 4 x (8 * 16) channels before the projection
    assert params["encoder"]["pool_proj"]["kernel"].shape == (4 * 4 * 128, 24)
    # the same square in two places: average pooling hardly tells them apart, flatten does
    a = np.ones((1, 100, 100, 3), np.float32)
    b = a.copy()
    a[:, 10:30, 10:30] = 0.0
    b[:, 70:90, 70:90] = 0.0
    feats = {}
    for pool, c in (("flatten", cfg), ("avg", M.make_config(**kw))):
        p = params if pool == "flatten" else M.init_params(c, jax.random.key(0))
        fa, fb = (np.asarray(M.encode_image(c, p, jnp.asarray(x)))[0] for x in (a, b))
        feats[pool] = np.linalg.norm(fa - fb) / np.linalg.norm(fa)
    assert feats["flatten"] > 3 * feats["avg"]
    checkpoint.save(tmp_path / "flat", cfg, params)
    cfg2, params2 = checkpoint.load(tmp_path / "flat")
    assert cfg2 == cfg
    np.testing.assert_array_equal(
        np.asarray(params2["encoder"]["pool_proj"]["kernel"]),
        np.asarray(params["encoder"]["pool_proj"]["kernel"]),
    )
    with pytest.raises(ValueError, match="encoder.pool"):
        M.make_config(**kw, pool="max")
    with pytest.raises(ValueError, match="encoder.pool_dim"):
        M.make_config(**kw, pool_dim=8)
