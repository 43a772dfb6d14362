"""Converter parity against the torch reference in dippest_jax/io/torch_reference.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from dippest_jax import model as M
from dippest_jax.cli import main as cli_main
from dippest_jax.io import checkpoint
from dippest_jax.io.convert import from_torch
from dippest_jax.io.torch_reference import make_torch_model, perturb_, torch_global_cond
from tests.helpers import random_problem

CONFIGS = {
    # kernel 3, FiLM scale+bias, two levels, one block a stage
    "k3_scale": M.make_config(
        width=16, blocks=(1, 1, 1, 1), down_dims=(16, 32), kernel_size=3, step_embed_dim=16
    ),
    # kernel 5, FiLM bias-only, three levels, ResNet-18 block counts, wider encoder
    "k5_bias": M.make_config(
        width=32,
        blocks=(2, 2, 2, 2),
        down_dims=(16, 32, 64),
        kernel_size=5,
        step_embed_dim=32,
        cond_predict_scale=False,
    ),
}


def rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.fixture(scope="module", params=sorted(CONFIGS))
def converted(request, tmp_path_factory):
    cfg = CONFIGS[request.param]
    tm = perturb_(make_torch_model(cfg), seed=7).eval()
    path = tmp_path_factory.mktemp("ckpt") / "model.pt"
    torch.save(tm.state_dict(), path)
    cfg2, params = from_torch(path)
    return cfg, tm, cfg2, params, path


def test_config_inferred_from_shapes(converted):
    cfg, _, cfg2, _, _ = converted
    assert cfg2 == cfg


def test_encoder_parity(converted, rng):
    cfg, tm, cfg2, params, _ = converted
    img = random_problem(rng, 3)[0]
    with torch.no_grad():
        ref = tm["vision_encoder"](torch.tensor(img).permute(0, 3, 1, 2)).numpy()
    out = M.encode_image(cfg2, params, jnp.asarray(img))
    assert out.shape == (3, cfg.encoder.out_dim)
    assert rel(out, ref) <= 1e-5


def test_unet_parity(converted, rng):
    cfg, tm, cfg2, params, _ = converted
    _, _, _, x, k = random_problem(rng, 3, t=32)
    cond = rng.normal(size=(3, cfg.unet.global_cond_dim)).astype(np.float32)
    with torch.no_grad():
        ref = tm["noise_pred_net"](torch.tensor(x), torch.tensor(k), torch.tensor(cond)).numpy()
    out = M.predict_noise_from_cond(cfg2, params, jnp.asarray(x), jnp.asarray(k), jnp.asarray(cond))
    assert rel(out, ref) <= 1e-5


def test_end_to_end_parity(converted, rng):
    cfg, tm, cfg2, params, _ = converted
    img, s, g, x, k = random_problem(rng, 2, t=24 if len(cfg.unet.down_dims) == 2 else 32)
    with torch.no_grad():
        c = torch_global_cond(tm, cfg, torch.tensor(img), torch.tensor(s), torch.tensor(g))
        ref = tm["noise_pred_net"](torch.tensor(x), torch.tensor(k), c).numpy()
    out = M.predict_noise(cfg2, params, *(jnp.asarray(a) for a in (img, s, g, x, k)))
    assert np.abs(ref).mean() > 0.05  # the reference is not trivially small
    assert rel(out, ref) <= 1e-5


def test_float16_and_workspace_payload(converted, tmp_path, rng):
    cfg, tm, _, params, _ = converted
    half = {k: v.half() for k, v in tm.state_dict().items()}
    torch.save({"state_dicts": {"ema_model": half, "model": {}}}, tmp_path / "ws.pt")
    cfg_h, params_h = from_torch(tmp_path / "ws.pt")
    assert cfg_h == cfg
    # float16 storage rounds each weight to ~3 significant digits
    img, s, g, x, k = random_problem(rng, 2, t=32)
    a = M.predict_noise(cfg, params, *(jnp.asarray(v) for v in (img, s, g, x, k)))
    b = M.predict_noise(cfg, params_h, *(jnp.asarray(v) for v in (img, s, g, x, k)))
    assert 0 < rel(b, a) < 2e-2


def test_single_part_and_prefix(converted, tmp_path):
    cfg, tm, _, params, _ = converted
    unet_only = tm["noise_pred_net"].state_dict()
    torch.save(unet_only, tmp_path / "u.pt")
    cu, pu = from_torch(tmp_path / "u.pt")
    assert cu.encoder is None and cu.unet == cfg.unet and set(pu) == {"unet"}
    enc_only = {f"nets.vision_encoder.{k}": v for k, v in tm["vision_encoder"].state_dict().items()}
    torch.save({"state_dict": enc_only}, tmp_path / "e.pt")
    ce, pe = from_torch(tmp_path / "e.pt")
    assert ce.unet is None and ce.encoder == cfg.encoder and set(pe) == {"encoder"}
    np.testing.assert_array_equal(
        pe["encoder"]["conv1"]["kernel"], params["encoder"]["conv1"]["kernel"]
    )


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda sd: sd.pop("noise_pred_net.mid_modules.1.blocks.0.block.1.bias"),
            "missing key noise_pred_net.mid_modules.1.blocks.0.block.1.bias",
        ),
        (
            lambda sd: sd.__setitem__("noise_pred_net.extra.weight", torch.zeros(3)),
            "unexpected key noise_pred_net.extra.weight",
        ),
        (
            lambda sd: sd.__setitem__("vision_encoder.layer2.0.bn2.weight", torch.zeros(7)),
            "vision_encoder.layer2.0.bn2.weight has shape",
        ),
        (
            lambda sd: sd.__setitem__("optimizer.step", torch.zeros(1)),
            "unexpected key 'optimizer.step'",
        ),
    ],
)
def test_bad_keys_raise_naming_the_key(converted, tmp_path, edit, message):
    _, tm, _, _, _ = converted
    sd = dict(tm.state_dict())
    edit(sd)
    torch.save(sd, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=message.replace(".", r"\.").replace("(", r"\(")):
        from_torch(tmp_path / "bad.pt")


def test_layout_overrides(converted):
    _, _, _, _, path = converted
    cfg, _ = from_torch(path, cond_order=("start", "goal", "image"), n_groups=8)
    assert cfg.layout.cond_order == ("start", "goal", "image")
    with pytest.raises(ValueError, match="layout_overrides: unknown"):
        from_torch(path, colour="red")


def test_cli_convert_roundtrip(converted, tmp_path, rng):
    cfg, _, _, params, path = converted
    assert cli_main(["convert", str(path), str(tmp_path / "out"), "--fp16"]) == 0
    cfg2, params2 = checkpoint.load(tmp_path / "out")
    assert cfg2 == cfg
    k = ("unet", "mid0", "cond", "kernel")
    a, b = params, params2
    for p in k:
        a, b = a[p], b[p]
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-3, atol=1e-3)


def test_export_to_torch_roundtrip(converted, rng):
    cfg, _, _, params, _ = converted
    from dippest_jax.io.convert import from_state_dict, to_state_dict

    sd = to_state_dict(params)
    fresh = make_torch_model(cfg)
    fresh.load_state_dict({k: torch.tensor(v) for k, v in sd.items()}, strict=True)
    cfg2, back = from_state_dict(sd)
    assert cfg2 == cfg
    for u, v in zip(jax.tree.leaves(params), jax.tree.leaves(back), strict=True):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
