"""The floor-relative image input (``LayoutConfig.image_input="floor"``): black-and-white maps
map to themselves, colourised maps to their occupancy, and a network reading it sees one map
whatever its colours."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax import model as M
from dippest_jax.io import checkpoint
from dippest_jax.training.data import make_problems
from dippest_jax.training.data.colour import colourise
from dippest_jax.training.train import TrainConfig, _warm_start_params
from tests.helpers import TINY_NET

SIZE = 32


def _cfg(image_input="floor"):
    return M.make_config(
        **TINY_NET,
        local=dict(channels=16),
        layout=M.LayoutConfig(image_size=(SIZE, SIZE), image_input=image_input),
    )


@pytest.fixture(scope="module")
def maps():
    probs = make_problems(7, 6, size=SIZE, min_dist=6.4, max_len=80, max_points=64)
    cfg = _cfg()
    s = M.pixels_to_net(cfg, jnp.asarray(probs["start"]))
    g = M.pixels_to_net(cfg, jnp.asarray(probs["goal"]))
    bw = np.repeat(probs["free"][..., None], 3, -1).astype(np.float32)
    keys = jax.random.split(jax.random.key(3), len(bw))
    plain = jax.vmap(lambda f, k: colourise(f, k, 0.25, 0.6, 0))(jnp.asarray(probs["free"]), keys)
    pads = jax.vmap(lambda f, k: colourise(f, k, 0.25, 0.6, 3))(jnp.asarray(probs["free"]), keys)
    px = np.round(np.concatenate([probs["start"], probs["goal"]], 1)).astype(int)  # [N, 4]
    return dict(cfg=cfg, free=probs["free"], s=s, g=g, px=px, bw=bw, plain=plain, pads=pads)


def test_black_and_white_maps_are_their_own_floor_relative_image(maps):
    got = M.floor_relative(maps["cfg"], jnp.asarray(maps["bw"]), maps["s"], maps["g"])
    np.testing.assert_array_equal(np.asarray(got), maps["bw"])


def test_colourised_maps_become_their_occupancy(maps):
    cfg, free = maps["cfg"], maps["free"]
    plain = np.asarray(M.floor_relative(cfg, maps["plain"], maps["s"], maps["g"]))
    # one floor colour, one obstacle colour (either darker or brighter): exactly the occupancy
    np.testing.assert_allclose(plain[..., 0], free.astype(np.float32), atol=1e-5)
    # floor pads (less than a third of the obstacles' contrast) vanish wherever the start and
    # the goal stand on the floor colour
    pads = np.asarray(M.floor_relative(cfg, maps["pads"], maps["s"], maps["g"]))[..., 0]
    padded, plain_img = np.asarray(maps["pads"]), np.asarray(maps["plain"])
    on_floor = np.array(
        [
            all(np.allclose(padded[i, y, x], plain_img[i, y, x]) for x, y in ((a, b), (c, d)))
            for i, (a, b, c, d) in enumerate(maps["px"])
        ]
    )
    assert on_floor.any()
    for i in np.flatnonzero(on_floor):
        np.testing.assert_allclose(pads[i], free[i].astype(np.float32), atol=1e-4)


def test_a_floor_network_reads_a_colourised_map_as_the_black_and_white_one(maps):
    cfg = maps["cfg"]
    params = M.init_params(cfg, jax.random.key(0))
    a = M.encode_problem(cfg, params, jnp.asarray(maps["bw"]), maps["s"], maps["g"])
    b = M.encode_problem(cfg, params, maps["plain"], maps["s"], maps["g"])
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-4)
    # an "rgb" network with the same weights tells the two apart
    rgb = dataclasses.replace(cfg, layout=dataclasses.replace(cfg.layout, image_input="rgb"))
    c = M.encode_problem(rgb, params, maps["plain"], maps["s"], maps["g"])
    assert np.abs(np.asarray(c[0]) - np.asarray(a[0])).max() > 1e-2


def test_encode_image_asks_for_the_start_and_the_goal():
    cfg = M.make_config(
        **TINY_NET,
        layout=M.LayoutConfig(image_size=(SIZE, SIZE), image_input="floor"),
    )
    params = M.init_params(cfg, jax.random.key(0))
    with pytest.raises(ValueError, match="encode_problem"):
        M.encode_image(cfg, params, jnp.ones((1, SIZE, SIZE, 3)))
    cond, _ = M.encode_problem(
        cfg, params, jnp.ones((1, SIZE, SIZE, 3)), jnp.zeros((1, 2)), jnp.zeros((1, 2))
    )
    assert cond.shape == (1, cfg.unet.global_cond_dim)


def test_bad_image_input_names_the_field():
    with pytest.raises(ValueError, match="layout.image_input"):
        M.make_config(layout=M.LayoutConfig(image_input="hsv"))


def test_checkpoints_record_the_image_input(tmp_path):
    cfg = _cfg()
    params = M.init_params(cfg, jax.random.key(1))
    checkpoint.save(tmp_path / "m", cfg, params)
    back, _ = checkpoint.load(tmp_path / "m")
    assert back.layout.image_input == "floor"
    # a config written before the field existed reads as the paper's input
    d = json.loads((tmp_path / "m" / "config.json").read_text())
    d = d.get("model", d)
    d["layout"].pop("image_input")
    assert M.ModelConfig.from_dict(d).layout.image_input == "rgb"


def test_train_config_takes_the_layout_and_warm_starts_across_inputs(tmp_path):
    model = dict(TINY_NET, local=dict(channels=16))
    rgb = TrainConfig(map_size=SIZE, model=model)
    floor = TrainConfig(map_size=SIZE, model=dict(model, layout={"image_input": "floor"}))
    assert floor.model_config().layout == M.LayoutConfig(
        image_size=(SIZE, SIZE), image_input="floor"
    )
    with pytest.raises(ValueError, match="model.layout"):
        TrainConfig(map_size=SIZE, model=dict(model, layout={"input": "floor"})).model_config()
    params = M.init_params(rgb.model_config(), jax.random.key(2))
    checkpoint.save(tmp_path / "rgb", rgb.model_config(), params)
    warm = dataclasses.replace(floor, init_from=str(tmp_path / "rgb"))
    got = _warm_start_params(warm, floor.model_config())
    leaves = zip(jax.tree.leaves(got), jax.tree.leaves(params), strict=True)
    assert all(np.array_equal(a, b) for a, b in leaves)


def test_floor_relative_free_mask(maps):
    from dippest_jax.planning.validity import (
        default_free_masks,
        free_mask_floor_relative,
        free_mask_from_image,
    )

    ends = (maps["px"][:, :2].astype(np.float32), maps["px"][:, 2:].astype(np.float32))
    bw = np.round(maps["bw"] * 255).astype(np.uint8)
    np.testing.assert_array_equal(free_mask_floor_relative(bw, *ends), free_mask_from_image(bw))
    plain = np.round(np.asarray(maps["plain"]) * 255).astype(np.uint8)
    np.testing.assert_array_equal(free_mask_floor_relative(plain, *ends), maps["free"])
    # NumPy on the host and JAX agree (exact in integers)
    dev = free_mask_floor_relative(jnp.asarray(plain), *map(jnp.asarray, ends))
    np.testing.assert_array_equal(np.asarray(dev), maps["free"])
    # a planner scores on the mask its network reads
    np.testing.assert_array_equal(default_free_masks(maps["cfg"], plain, *ends), maps["free"])
    rgb = dataclasses.replace(maps["cfg"].layout, image_input="rgb")
    rgb_mask = default_free_masks(maps["cfg"].replace(layout=rgb), plain, *ends)
    np.testing.assert_array_equal(rgb_mask, free_mask_from_image(plain))


def test_plan_computes_the_default_mask_on_the_device_as_the_host_does(maps):
    """``Planner.plan`` with no ``free_masks`` scores on the mask computed inside its program:
    the same plans and validity as with the host's NumPy mask passed in."""
    from dippest_jax.planning.planner import Planner
    from dippest_jax.planning.validity import default_free_masks

    cfg = maps["cfg"]
    planner = Planner(cfg, M.init_params(cfg, jax.random.key(0)))
    plain = np.round(np.asarray(maps["plain"]) * 255).astype(np.uint8)
    ends = (maps["px"][:, :2].astype(np.float32), maps["px"][:, 2:].astype(np.float32))
    kw = dict(steps=2, num_samples=2, horizon=16)
    host = default_free_masks(cfg, plain, *ends)
    assert isinstance(host, np.ndarray) and not host.all()
    got = planner.plan(plain, *ends, jax.random.key(1), **kw)
    ref = planner.plan(plain, *ends, jax.random.key(1), free_masks=host, **kw)
    np.testing.assert_array_equal(np.asarray(got.samples), np.asarray(ref.samples))
    np.testing.assert_array_equal(np.asarray(got.sample_valid), np.asarray(ref.sample_valid))
    np.testing.assert_array_equal(
        np.asarray(got.sample_free_fraction), np.asarray(ref.sample_free_fraction)
    )
