import dataclasses
import json
import subprocess
import sys

import jax
import numpy as np
import pytest

from dippest_jax.cli import EXAMPLE_MAP, main
from dippest_jax.diffusion.schedulers import NoiseSchedule
from dippest_jax.io import checkpoint
from dippest_jax.io.viz import load_rgb
from dippest_jax.planning.planner import Planner, default_horizon, load_planner
from dippest_jax.planning.validity import free_mask_from_image, score_path


@pytest.fixture(scope="module")
def planner(tiny):
    cfg, params = tiny
    return Planner(cfg, params, "tiny", horizon_buckets=(16, 32))


@pytest.fixture(scope="module")
def example():
    img = load_rgb(EXAMPLE_MAP)
    rec = json.loads(EXAMPLE_MAP.with_suffix(".json").read_text())
    return img[None], np.float32([rec["start"]]), np.float32([rec["goal"]])


def test_plan_returns_scored_pixel_paths(planner, example):
    img, s, g = example
    res = planner.plan(
        img, s, g, jax.random.key(0), steps=2, num_samples=3, horizon=16, inpaint=True
    )
    assert res.paths.shape == (1, 16, 2) and res.samples.shape == (1, 3, 16, 2)
    # inpainting pins the endpoints exactly, in the caller's pixels
    np.testing.assert_allclose(np.asarray(res.paths[0, 0]), s[0], atol=1e-3)
    np.testing.assert_allclose(np.asarray(res.paths[0, -1]), g[0], atol=1e-3)
    free = free_mask_from_image(img[0])
    for j in range(3):
        sc = score_path(free, res.samples[0, j], s[0], g[0], 2.0, 3.0)
        assert bool(sc["valid"]) == bool(res.sample_valid[0, j])
        assert float(sc["length"]) == pytest.approx(float(res.sample_length[0, j]), rel=1e-5)
    # the selected sample is the shortest valid one, else the one with most free points
    if np.any(res.sample_valid):
        lens = np.where(res.sample_valid[0], res.sample_length[0], np.inf)
        assert float(res.length[0]) == pytest.approx(lens.min())


def test_a_replaced_network_plans_with_its_own_program(planner, example):
    """``dataclasses.replace`` with another network (here another image input) plans with that
    network, not with the programs compiled for the first: the copy starts its own cache."""
    img, s, g = example
    img = (img * 0.5 + 60).astype(np.uint8)  # grey on grey: the floor-relative input differs
    kw = dict(steps=2, num_samples=1, horizon=16)
    first = planner.plan(img, s, g, jax.random.key(0), **kw)
    layout = dataclasses.replace(planner.cfg.layout, image_input="floor")
    other = dataclasses.replace(planner, cfg=planner.cfg.replace(layout=layout))
    got = other.plan(img, s, g, jax.random.key(0), **kw)
    fresh = Planner(other.cfg, planner.params, "tiny", horizon_buckets=(16, 32))
    want = fresh.plan(img, s, g, jax.random.key(0), **kw)
    np.testing.assert_array_equal(np.asarray(got.paths), np.asarray(want.paths))
    assert not np.allclose(np.asarray(got.paths), np.asarray(first.paths))


def test_the_free_mask_is_the_same_from_numpy_and_jax(rng):
    """Luminance > threshold, exact in integers: a NumPy image (answered on the host) and a JAX
    array give one mask, equal to the float formula away from exact ties."""
    img = rng.integers(0, 256, (3, 40, 50, 3), dtype=np.uint8)
    img[0, :5, :5] = 127  # luminance just below 0.5
    img[0, 5:10, :5] = 128  # and just above
    for thr in (0.5, 0.3, 0.71):
        host = free_mask_from_image(img, thr)
        dev = free_mask_from_image(jax.numpy.asarray(img), thr)
        assert isinstance(host, np.ndarray) and host.dtype == bool and host.shape == (3, 40, 50)
        np.testing.assert_array_equal(host, np.asarray(dev))
        lum = img.astype(np.float64) @ np.array([0.299, 0.587, 0.114]) / 255.0
        away = np.abs(lum - thr) > 1e-6
        np.testing.assert_array_equal(host[away], (lum > thr)[away])
    assert not free_mask_from_image(img)[0, 0, 0] and free_mask_from_image(img)[0, 6, 0]


def test_any_image_size_and_batched_equals_single(planner, rng):
    img = (rng.uniform(size=(3, 60, 80, 3)) * 255).astype(np.uint8)
    s = rng.uniform(0, 59, (3, 2)).astype(np.float32)
    g = rng.uniform(0, 59, (3, 2)).astype(np.float32)
    key = jax.random.key(4)
    res = planner.plan(img, s, g, key, steps=2, horizon=16)
    keys = jax.random.split(key, 3)
    res_k = planner.plan(img, s, g, keys, steps=2, horizon=16)
    np.testing.assert_array_equal(np.asarray(res.paths), np.asarray(res_k.paths))
    for i in range(3):
        single = planner.plan(
            img[i : i + 1], s[i : i + 1], g[i : i + 1], keys[i : i + 1], steps=2, horizon=16
        )
        np.testing.assert_allclose(np.asarray(res.paths[i]), np.asarray(single.paths[0]), atol=1e-4)
        assert bool(res.valid[i]) == bool(single.valid[0])


def test_default_horizon_picks_a_training_bucket():
    # distance 40 px at the network's size: need 2 * 40 + 8 = 88 -> bucket 128
    assert default_horizon([[10, 10]], [[50, 10]], (100, 100), (100, 100), (64, 128, 256)) == 128
    assert default_horizon([[0, 0]], [[99, 99]], (100, 100), (100, 100), (64, 128)) == 128
    # no buckets: round 88 up to a multiple of 8
    assert default_horizon([[10, 10]], [[50, 10]], (100, 100), (100, 100)) == 88


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda i, s, g: (i.astype(np.float32), s, g), "images: expected dtype uint8"),
        (lambda i, s, g: (i[0], s, g), "images: expected rank 4"),
        (lambda i, s, g: (i, s + 200, g), "starts: every point must lie inside the 100x100 image"),
        (lambda i, s, g: (i, s, g * np.nan), "goals: contains NaN"),
        (lambda i, s, g: (i, s[:, :1], g), r"starts: expected shape \[1, 2\]"),
    ],
)
def test_bad_input(planner, example, change, message):
    with pytest.raises(ValueError, match=message):
        planner.plan(*change(*example), jax.random.key(0), steps=2, horizon=16)


def test_checkpoint_roundtrip_and_errors(tiny, tmp_path):
    cfg, params = tiny
    checkpoint.save(
        tmp_path / "ck",
        cfg,
        params,
        weights_dtype="float16",
        metadata={"train_config": {"buckets": [16, 32]}},
    )
    p = load_planner(tmp_path / "ck")
    assert p.cfg == cfg and p.horizon_buckets == (16, 32)
    a, b = jax.tree.leaves(params), jax.tree.leaves(p.params)
    assert all(np.allclose(u, v, rtol=1e-3, atol=1e-3) for u, v in zip(a, b, strict=True))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_planner(tmp_path / "nope")
    raw = (tmp_path / "ck" / "params.msgpack").read_bytes()
    (tmp_path / "ck" / "params.msgpack").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="params.msgpack is truncated or corrupt"):
        load_planner(tmp_path / "ck")
    (tmp_path / "ck" / "params.msgpack").unlink()
    with pytest.raises(FileNotFoundError, match="params.msgpack is missing"):
        load_planner(tmp_path / "ck")
    other = cfg.replace(unet=cfg.unet.__class__(**{**cfg.unet.__dict__, "kernel_size": 5}))
    checkpoint.save(tmp_path / "ck2", cfg, params)
    (tmp_path / "ck2" / "config.json").write_text(
        (tmp_path / "ck2" / "config.json")
        .read_text()
        .replace('"kernel_size": 3', '"kernel_size": 5')
    )
    assert other.unet.kernel_size == 5
    with pytest.raises(ValueError, match="has shape"):
        checkpoint.load(tmp_path / "ck2")


def test_int8_checkpoint_is_per_channel_and_a_quarter_of_float32(tiny, tmp_path):
    cfg, params = tiny
    checkpoint.save(tmp_path / "f32", cfg, params)
    checkpoint.save(tmp_path / "i8", cfg, params, weights_dtype="int8")
    size = lambda d: (tmp_path / d / "params.msgpack").stat().st_size
    assert size("i8") < 0.3 * size("f32")
    _, back = checkpoint.load(tmp_path / "i8")
    for (path, a), b in zip(
        jax.tree_util.tree_leaves_with_path(params), jax.tree.leaves(back), strict=True
    ):
        a, b = np.asarray(a), np.asarray(b)
        assert b.dtype == np.float32 and b.shape == a.shape
        if a.ndim >= 2:  # within half a quantisation step of its output channel
            step = np.abs(a.reshape(-1, a.shape[-1])).max(0) / 127
            assert np.all(np.abs(a - b) <= step / 2 + 1e-7), path
        else:
            assert np.allclose(a, b, rtol=1e-3, atol=1e-4), path


def test_cli_plan_writes_overlay_and_json(tiny, tmp_path):
    cfg, params = tiny
    checkpoint.save(tmp_path / "ck", cfg, params)
    out, js = tmp_path / "plan.png", tmp_path / "plan.json"
    rc = main(
        [
            "plan",
            "--checkpoint",
            str(tmp_path / "ck"),
            "--out",
            str(out),
            "--json",
            str(js),
            "--steps",
            "2",
            "--samples",
            "2",
            "--horizon",
            "16",
            "--guidance",
            "30",
        ]
    )
    assert rc == 0
    assert load_rgb(out).shape[0] >= 500
    rec = json.loads(js.read_text())
    assert len(rec["path"]) == 16 and rec["num_samples"] == 2 and rec["guidance"] == 30.0
    assert main(["plan", "--checkpoint", str(tmp_path / "nope")]) == 2


def test_cli_help_runs():
    r = subprocess.run(
        [sys.executable, "-m", "dippest_jax.cli", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    for cmd in ("plan", "convert", "train", "eval-sim"):
        assert cmd in r.stdout
    assert "Compiled programs are cached in" in r.stdout  # where the cache lives


def test_the_compilation_cache_folder(monkeypatch, tmp_path):
    from dippest_jax.cli import cache_dir

    monkeypatch.setenv("DIPPEST_CACHE_DIR", str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c"
    monkeypatch.setenv("DIPPEST_CACHE_DIR", "off")
    assert cache_dir() is None
    monkeypatch.delenv("DIPPEST_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert cache_dir() == tmp_path / "x" / "dippest-jax" / "jax"


def test_plan_leaves_the_persistent_cache_off_and_other_commands_turn_it_on(monkeypatch, tmp_path):
    import dippest_jax.cli as cli

    calls = []
    monkeypatch.setattr(cli, "enable_compilation_cache", lambda: calls.append(1))
    assert cli.main(["plan", "--checkpoint", str(tmp_path / "nope")]) == 2
    assert calls == []  # dippest plan keeps its whole program instead (io.programs)
    assert cli.main(["convert", str(tmp_path / "nope.pt"), str(tmp_path / "o")]) == 2
    assert calls == [1]


def test_a_compiled_program_is_kept_and_loaded_instead_of_traced(
    tiny, example, tmp_path, monkeypatch
):
    """``program_cache``: the first plan keeps its compiled program in the folder, a new planner
    (a new process's) loads it without tracing, and both plan exactly as a planner without it;
    the checkpoint's parameter shapes are kept there too; a corrupt file is compiled again."""
    import dippest_jax.planning.planner as planner_module

    img, s, g = example
    checkpoint.save(tmp_path / "ck", *tiny)
    kw = dict(steps=2, num_samples=2, horizon=16)
    plain = load_planner(tmp_path / "ck").plan(img, s, g, jax.random.key(0), **kw)
    first = load_planner(tmp_path / "ck", program_cache=tmp_path / "p")
    a = first.plan(img, s, g, jax.random.key(0), **kw)
    kept = list((tmp_path / "p").glob("plan-*.jaxexec"))
    assert len(kept) == 1
    assert len(list((tmp_path / "p").glob("template-*.json"))) == 1

    def no_trace(*a, **k):
        raise AssertionError("traced again")

    monkeypatch.setattr(planner_module, "_plan", no_trace)
    monkeypatch.setattr(checkpoint, "template", no_trace)
    again = load_planner(tmp_path / "ck", program_cache=tmp_path / "p")
    b = again.plan(img, s, g, jax.random.key(0), **kw)
    for x, y, z in zip(jax.tree.leaves(plain), jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-5)
        np.testing.assert_array_equal(np.asarray(y), np.asarray(z))
    # another program (other steps) is traced and kept beside the first
    monkeypatch.undo()
    again.plan(img, s, g, jax.random.key(0), steps=3, num_samples=2, horizon=16)
    assert len(list((tmp_path / "p").glob("plan-*.jaxexec"))) == 2
    # a truncated file is compiled again, with the same result
    kept[0].write_bytes(kept[0].read_bytes()[:100])
    c = load_planner(tmp_path / "ck", program_cache=tmp_path / "p").plan(
        img, s, g, jax.random.key(0), **kw
    )
    for y, z in zip(jax.tree.leaves(a), jax.tree.leaves(c), strict=True):
        np.testing.assert_array_equal(np.asarray(y), np.asarray(z))
    # a file that loads but whose program fails when called (what an executable that JAX had
    # loaded from its persistent compilation cache serialises to on the CPU): the plan is
    # compiled again, with the same result, and the file removed
    from jax.experimental import serialize_executable as se

    def broken(*a, **k):
        def run(*args):
            raise jax.errors.JaxRuntimeError("NOT_FOUND: Function fusion not found")

        return run

    monkeypatch.setattr(se, "deserialize_and_load", broken)
    d = load_planner(tmp_path / "ck", program_cache=tmp_path / "p").plan(
        img, s, g, jax.random.key(0), **kw
    )
    for y, z in zip(jax.tree.leaves(a), jax.tree.leaves(d), strict=True):
        np.testing.assert_array_equal(np.asarray(y), np.asarray(z))
    assert not kept[0].exists()


def test_plan_says_why_a_problem_has_no_valid_path():
    from dippest_jax.planning.validity import diagnose_problem

    free = np.ones((20, 30), bool)
    free[:, 14:16] = False  # a wall from top to bottom
    free[5, 5] = False
    assert "start (5, 5) lies on an obstacle" in diagnose_problem(free, (5, 5), (25, 5))
    assert "goal (40, 5) lies outside" in diagnose_problem(free, (2, 2), (40, 5))
    assert "separate free regions" in diagnose_problem(free, (2, 2), (25, 5))
    free[10, 14:16] = True  # a door: the exact planner gets through
    assert diagnose_problem(free, (2, 2), (25, 5)) is None
    free[10, 14] = False
    free[11, 15] = False  # only a diagonal gap is left: no corner cutting, so no path
    free[10, 15], free[11, 14] = True, True
    assert "separate free regions" in diagnose_problem(free, (2, 2), (25, 5))


def test_a_legacy_prng_key_plans_like_a_typed_one(planner, example):
    img, s, g = example
    a = planner.plan(img, s, g, jax.random.key(3), steps=2, horizon=16)
    b = planner.plan(img, s, g, jax.random.PRNGKey(3), steps=2, horizon=16)
    np.testing.assert_array_equal(np.asarray(a.paths), np.asarray(b.paths))
    with pytest.raises(ValueError, match="key"):
        planner.plan(img, s, g, np.zeros(3, np.float32), steps=2, horizon=16)


def test_default_plan_on_the_bundled_example_is_valid(tmp_path):
    """README's first command: the shipped checkpoint plans a valid path on the example map."""
    js = tmp_path / "plan.json"
    assert main(["plan", "--out", str(tmp_path / "plan.png"), "--json", str(js)]) == 0
    rec = json.loads(js.read_text())
    assert rec["valid"], rec
    assert (tmp_path / "plan.png").stat().st_size > 0


def test_a_path_with_a_nan_point_is_never_valid():
    free = np.ones((10, 10), bool)  # every pixel free: only the NaN can make it invalid
    path = np.float32([[1, 1], [2, 2], [np.nan, 3], [4, 4]])
    res = score_path(free, path, path[0], path[-1])
    assert not bool(res["valid"]) and not bool(res["collision_free"])
    assert bool(score_path(free, path[[0, 1, 3]], path[0], path[-1])["valid"])


def test_the_planner_samples_with_the_checkpoints_noise_schedule(tiny, example, tmp_path):
    cfg, params = tiny
    checkpoint.save(tmp_path / "paper", cfg, params, metadata={"converted_from": "x.ckpt"})
    rec = {"num_train_timesteps": 50, "beta_schedule": "linear", "horizon_buckets": [16]}
    checkpoint.save(tmp_path / "own", cfg, params, metadata={"schedule": rec})
    paper, own = load_planner(tmp_path / "paper"), load_planner(tmp_path / "own")
    assert paper.schedule == NoiseSchedule()  # a converted checkpoint: the paper's schedule
    assert own.schedule == NoiseSchedule(50, "linear") and own.horizon_buckets == (16,)
    over = load_planner(tmp_path / "own", schedule={"num_train_timesteps": 100})
    assert over.schedule == NoiseSchedule(100, "linear")
    img, s, g = example
    plan = lambda p: np.asarray(p.plan(img, s, g, jax.random.key(0), steps=5, horizon=16).paths)
    # the same weights under another schedule give another path; the record decides which
    same = Planner(cfg, params, "x", (16,), NoiseSchedule(50, "linear"))
    np.testing.assert_array_equal(plan(own), plan(same))
    assert not np.allclose(plan(own), plan(paper))
    v = load_planner(tmp_path / "own", schedule={"prediction_type": "v_prediction"})
    assert v.schedule.prediction_type == "v_prediction"  # a v-predicting student's
    with pytest.raises(ValueError, match="prediction_type"):
        load_planner(tmp_path / "own", schedule={"prediction_type": "sample"})
    with pytest.raises(ValueError, match="beta_schedule"):
        NoiseSchedule(beta_schedule="cosine")


def test_the_planner_plans_with_the_guidance_its_checkpoint_recommends(tiny, example, tmp_path):
    from dippest_jax.diffusion.guidance import GuidanceConfig
    from dippest_jax.io.checkpoint import update_metadata

    cfg, params = tiny
    checkpoint.save(tmp_path / "ck", cfg, params, metadata={"note": "kept"})
    assert load_planner(tmp_path / "ck").guidance == GuidanceConfig()  # none recorded: off
    meta = update_metadata(tmp_path / "ck", guidance={"scale": 5.0, "sigmas": [1.0, 3.0]})
    assert meta["note"] == "kept" and checkpoint.load(tmp_path / "ck")[1].keys() == params.keys()
    p = load_planner(tmp_path / "ck")
    assert p.guidance == GuidanceConfig(scale=5.0, sigmas=(1.0, 3.0))
    img, s, g = example
    kw = dict(steps=2, horizon=16)
    a = p.plan(img, s, g, jax.random.key(0), **kw)
    b = p.plan(img, s, g, jax.random.key(0), guidance=GuidanceConfig(5.0, sigmas=(1.0, 3.0)), **kw)
    np.testing.assert_array_equal(np.asarray(a.paths), np.asarray(b.paths))
    assert not load_planner(tmp_path / "ck", guidance=0.0).guidance.on  # the caller's wins
    assert load_planner(tmp_path / "ck", guidance=30).guidance == GuidanceConfig(scale=30.0)
    with pytest.raises(ValueError, match="guidance.scale"):
        load_planner(tmp_path / "ck", guidance=-1.0)
    update_metadata(tmp_path / "ck", guidance={"scael": 5.0})
    with pytest.raises(ValueError, match="metadata.guidance"):
        load_planner(tmp_path / "ck")


def test_dippest_loads_its_fast_local_network_with_the_default_global_plan(
    monkeypatch, tiny, tmp_path
):
    """With no checkpoint named, DiPPeST's local frames use ``dipper_wave_fast`` and its global
    plan the default ``dipper_wave``; a named checkpoint plans both, unless a global one is
    named too."""
    from dippest_jax.planning.planner import (
        CHECKPOINT_ENV,
        DEFAULT_CHECKPOINT,
        DEFAULT_LOCAL_CHECKPOINT,
        load_dippest_planners,
    )

    monkeypatch.delenv(CHECKPOINT_ENV, raising=False)
    local, glob = load_dippest_planners()
    assert local.source == str(DEFAULT_LOCAL_CHECKPOINT)
    assert glob.source == str(DEFAULT_CHECKPOINT)
    assert local.cfg.layout.image_size == (50, 50) and glob.cfg.layout.image_size == (100, 100)
    cfg, params = tiny
    checkpoint.save(tmp_path / "t", cfg, params)
    local, glob = load_dippest_planners(tmp_path / "t")
    assert local.source == str(tmp_path / "t") and glob is None
    local, glob = load_dippest_planners(tmp_path / "t", DEFAULT_CHECKPOINT)
    assert glob.source == str(DEFAULT_CHECKPOINT)
    monkeypatch.setenv(CHECKPOINT_ENV, str(tmp_path / "t"))
    local, glob = load_dippest_planners()
    assert local.source == str(tmp_path / "t") and glob is None
