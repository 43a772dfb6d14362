import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from dippest_jax.training.data import make_problems
from dippest_jax.training.train import TrainConfig, bucket_data, tiny_train_config, train

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def problems():
    return make_problems(0, 48, chunk=48)


def test_resume_equals_uninterrupted(problems, tmp_path):
    tc = tiny_train_config(steps=4, ckpt_every=2, log_every=1, buckets=(64,))
    full = train(tc, tmp_path / "a", problems, progress=False)
    # interrupted twice (max_total_s=0, then max_wall_s=0: each stops after one more step, with
    # a state checkpoint), then resumed
    one = train(tc, tmp_path / "b", problems, progress=False, max_total_s=0.0)
    two = train(tc, tmp_path / "b", problems, progress=False, max_wall_s=0.0)
    assert (int(one.step), int(two.step)) == (1, 2)
    resumed = train(tc, tmp_path / "b", problems, progress=False)
    assert int(full.step) == int(resumed.step) == 4
    for u, v in zip(jax.tree.leaves(full.params), jax.tree.leaves(resumed.params), strict=True):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    for u, v in zip(
        jax.tree.leaves(full.ema_params), jax.tree.leaves(resumed.ema_params), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    losses = [json.loads(line) for line in (tmp_path / "a" / "loss.jsonl").read_text().splitlines()]
    assert [r["step"] for r in losses] == [1, 2, 3, 4]
    assert all(np.isfinite(r["loss"]) for r in losses)
    meta = json.loads((tmp_path / "a" / "model" / "config.json").read_text())["metadata"]
    assert meta["steps"] == 4 and meta["train_config"]["buckets"] == [64]


def test_buckets_are_nested(problems):
    b = bucket_data(problems, (64, 128, 256))
    n = problems["n_points"]
    assert len(b[256]["free"]) == len(n)
    assert len(b[64]["free"]) == int((n <= 64).sum())
    assert b[128]["path"].shape[1:] == (128, 2)


def test_thinned_paths_keep_every_stride_th_point_and_the_goal(problems):
    from dippest_jax.training.train import thin_paths

    path, n = problems["path"], problems["n_points"]
    thin, m = thin_paths(path, n, 2)
    assert thin.shape[1] == (path.shape[1] - 1 + 1) // 2 + 1
    for i in range(len(n)):
        want = np.concatenate([path[i, : n[i] - 1 : 2], path[i, n[i] - 1 : n[i]]])
        np.testing.assert_array_equal(thin[i, : m[i]], want)
        pad = thin[i, m[i] :]  # the goal repeated (the stored paths' padding, to float rounding)
        np.testing.assert_allclose(pad, np.broadcast_to(problems["goal"][i], pad.shape), atol=1e-4)
    assert thin_paths(path, n, 1)[0] is path
    # bucket sizes count the thinned points
    b = bucket_data(problems, (64,), stride=2)
    assert len(b[64]["free"]) == int((m <= 64).sum()) > int((n <= 64).sum())


def test_a_network_smaller_than_its_maps_trains_on_resized_maps(problems, tmp_path):
    """net_size: the batch's images come at the network's size, its points scaled into them;
    the checkpoint records the map size, and the planner reads the full-size maps."""
    from dippest_jax.planning.planner import load_planner
    from dippest_jax.training.evaluate import problem_kw
    from dippest_jax.training.train import make_batch

    tc = tiny_train_config(net_size=50, buckets=(128,), steps=2, batch_size=4)
    assert tc.path_stride == 2 and tc.model_config().layout.image_size == (50, 50)
    data = bucket_data(problems, (128,), tc.path_stride)[128]
    img, s, g, p, _ = make_batch(tc, data, jax.random.key(0))
    assert img.shape == (4, 50, 50, 3) and p.shape == (4, 128, 2)
    assert float(img.min()) >= 0 and float(img.max()) <= 1
    assert float(np.max(np.asarray(p))) <= 49 and float(np.max(np.asarray(s))) <= 49
    # the points step at most ~1.5 network px
    assert float(np.max(np.linalg.norm(np.diff(np.asarray(p), axis=1), axis=-1))) < 1.5
    train(tc, tmp_path / "run", problems, progress=False)
    planner = load_planner(tmp_path / "run" / "model")
    assert planner.map_size == 100 and problem_kw(planner) == {}
    r = planner.plan(
        np.stack(
            [np.repeat(f[..., None], 3, -1).astype(np.uint8) * 255 for f in problems["free"][:2]]
        ),
        problems["start"][:2],
        problems["goal"][:2],
        jax.random.key(1),
        free_masks=problems["free"][:2],
    )
    assert r.paths.shape[0] == 2 and np.isfinite(np.asarray(r.paths)).all()
    assert float(np.max(np.asarray(r.paths))) <= 99.5
    with pytest.raises(ValueError, match="net_size"):
        TrainConfig(net_size=120)


def test_config_json_roundtrip():
    tc = TrainConfig()
    d = json.loads(json.dumps(tc.to_dict()))
    assert TrainConfig.from_dict(d) == dataclasses.replace(tc, model={**d["model"]})
    with pytest.raises(ValueError, match="unknown TrainConfig field"):
        TrainConfig.from_dict({"stepz": 3})


def test_a_family_mix_weights_the_training_maps():
    """TrainConfig.families: a name repeated is drawn that much more often; the tuple survives
    JSON; an unknown name is refused."""
    from dippest_jax.training.data import FAMILIES, make_problems

    tc = TrainConfig(families=("maze", "maze", "maze", "rects"))
    assert TrainConfig.from_dict(json.loads(json.dumps(tc.to_dict()))).families == tc.families
    fam = make_problems(5, 40, families=tc.families, size=32, min_dist=6.0, max_len=80)["family"]
    named = np.asarray(tc.families)[fam]
    assert set(named) <= {"maze", "rects"} and (named == "maze").mean() > 0.5
    assert TrainConfig().families == FAMILIES
    with pytest.raises(ValueError, match="families"):
        TrainConfig(families=("mazes",))


@pytest.mark.slow  # an option the shipped recipe leaves off
def test_colour_fraction_mixes_black_and_white_and_coloured_maps(problems):
    from dippest_jax.training.train import make_batch

    data = bucket_data(problems, (256,))[256]
    key = jax.random.key(5)

    def kinds(**kw):
        tc = TrainConfig(batch_size=64, buckets=(256,), **kw)
        img = np.asarray(make_batch(tc, data, key)[0])
        # a black-and-white image holds only 0 and 1 in every channel
        return np.all((img == 0) | (img == 1), axis=(1, 2, 3))

    assert kinds().all() and not kinds(colour=True).any()
    mixed = kinds(colour=True, colour_fraction=0.5)
    assert 16 < mixed.sum() < 48
    # the batch's maps and paths do not depend on the mix
    a = make_batch(TrainConfig(batch_size=64, buckets=(256,)), data, key)
    b = make_batch(
        TrainConfig(batch_size=64, buckets=(256,), colour=True, colour_fraction=0.5), data, key
    )
    np.testing.assert_array_equal(np.asarray(a[3]), np.asarray(b[3]))
    with pytest.raises(ValueError, match="colour_fraction"):
        TrainConfig(colour_fraction=1.5)


@pytest.mark.parametrize("path", sorted((ROOT / "experiments" / "configs").glob("*.json")))
def test_shipped_training_configs_load(path):
    """Every config a device script may run parses and describes a valid model."""
    tc = TrainConfig.from_dict(json.loads(path.read_text()))
    tc.model_config()
    assert tc.data_seed != tc.val_seed
    for src in (tc.init_from, tc.init_encoder_from):
        if src and not src.startswith("/tmp/"):
            assert (ROOT / src / "config.json").is_file(), src


SHARD_SCRIPT = """
import json, sys
import jax, numpy as np
from dippest_jax.training.train import tiny_train_config, train
# a one-level U-Net and a two-stage encoder: the same data-parallel step, half the compile time
small = dict(width=16, blocks=(1, 1), down_dims=(16,), kernel_size=3, step_embed_dim=16)
tc = tiny_train_config(model=small, steps=2, buckets=(64,), batch_size=8)
with np.load(sys.argv[2]) as z:
    problems = {k: z[k] for k in z.files}
st = train(tc, sys.argv[1], problems, progress=False)
total = sum(np.abs(np.asarray(x)).sum() for x in jax.tree.leaves(st.params))
print(json.dumps({"devices": jax.device_count(), "sum": float(total)}))
"""


@pytest.mark.slow  # several devices: test_parallel.py's in planning
def test_data_parallel_on_two_cpu_devices_matches_one(problems, tmp_path):
    np.savez(tmp_path / "problems.npz", **{k: v[:32] for k, v in problems.items()})
    procs = {}
    for n in (1, 2):  # both at once: each is mostly one compile thread
        env = {
            **os.environ,
            "XLA_FLAGS": f"--xla_force_host_platform_device_count={n}",
            "JAX_PLATFORMS": "cpu",
            "PYTHONPATH": str(ROOT),
        }
        procs[n] = subprocess.Popen(
            [
                sys.executable,
                "-c",
                SHARD_SCRIPT,
                str(tmp_path / f"r{n}"),
                str(tmp_path / "problems.npz"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
    out = {}
    for n, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=600)
        assert proc.returncode == 0, stderr[-2000:]
        out[n] = json.loads(stdout.strip().splitlines()[-1])
    assert out[1]["devices"] == 1 and out[2]["devices"] == 2
    assert out[2]["sum"] == pytest.approx(out[1]["sum"], rel=1e-5)


def test_warm_start_loads_weights_and_checks_the_model(tmp_path):
    from dippest_jax.io import checkpoint
    from dippest_jax.model import init_params
    from dippest_jax.training.train import init_state

    tc = tiny_train_config()
    cfg = tc.model_config()
    src = init_params(cfg, jax.random.key(42))
    checkpoint.save(tmp_path / "src", cfg, src, metadata={"steps": 7})
    state = init_state(dataclasses.replace(tc, init_from=str(tmp_path / "src")))
    assert int(state.step) == 0
    for a, b, c in zip(
        jax.tree.leaves(src),
        jax.tree.leaves(state.params),
        jax.tree.leaves(state.ema_params),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
    other = dataclasses.replace(tc, model={**tc.model, "down_dims": (16, 64)})
    with pytest.raises(ValueError, match="init_from"):
        init_state(dataclasses.replace(other, init_from=str(tmp_path / "src")))


def test_warm_start_moves_a_network_to_larger_images(tmp_path):
    """A propagating map-reading network trained on 50 px images warm-starts the same network
    on 100 px images with more wavefront sweeps (no weight depends on either); a change that
    does change a weight's shape is still refused."""
    from dippest_jax.io import checkpoint
    from dippest_jax.model import init_params
    from dippest_jax.training.train import init_state

    local = dict(channels=16, stride=2, endpoints=True, fields=True, sigma=1.0, propagate=8)
    model = dict(width=16, blocks=(1, 1, 1, 1), down_dims=(16, 32), kernel_size=3,
                 step_embed_dim=16, local=local)  # fmt: skip
    small = tiny_train_config(model=model, net_size=50, buckets=(64,))
    cfg = small.model_config()
    assert cfg.layout.image_size == (50, 50)
    src = init_params(cfg, jax.random.key(3))
    checkpoint.save(tmp_path / "src", cfg, src, metadata={"steps": 5})
    big = tiny_train_config(model={**model, "local": {**local, "propagate": 16}}, buckets=(128,))
    assert big.model_config().layout.image_size == (100, 100)
    state = init_state(dataclasses.replace(big, init_from=str(tmp_path / "src")))
    for a, b in zip(jax.tree.leaves(src), jax.tree.leaves(state.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    wider = tiny_train_config(model={**model, "local": {**local, "channels": 32}})
    with pytest.raises(ValueError, match="init_from"):
        init_state(dataclasses.replace(wider, init_from=str(tmp_path / "src")))
    no_prop = tiny_train_config(model={**model, "local": {**local, "propagate": 0}})
    with pytest.raises(ValueError, match="init_from"):
        init_state(dataclasses.replace(no_prop, init_from=str(tmp_path / "src")))


def test_encoder_warm_start_keeps_a_new_unet(tmp_path):
    from dippest_jax.io import checkpoint
    from dippest_jax.model import init_params
    from dippest_jax.training.train import init_state

    tc = tiny_train_config()
    # source weights: random values of the tiny model's shapes (no init to compile)
    shapes = jax.eval_shape(lambda: init_params(tc.model_config(), jax.random.key(0)))
    rng = np.random.default_rng(0)
    src = jax.tree.map(lambda a: rng.normal(size=a.shape).astype(np.float32), shapes)
    checkpoint.save(tmp_path / "src", tc.model_config(), src, metadata={"steps": 7})
    shallow = dataclasses.replace(
        tc, model={**tc.model, "down_dims": (16,)}, init_encoder_from=str(tmp_path / "src")
    )
    state = init_state(shallow)
    for a, b, c in zip(
        jax.tree.leaves(src["encoder"]),
        jax.tree.leaves(state.params["encoder"]),
        jax.tree.leaves(state.ema_params["encoder"]),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
    # the U-Net is the new (one-level) network's, initialised as without the warm start
    fresh = init_params(shallow.model_config(), jax.random.fold_in(jax.random.key(tc.seed), 0))
    assert jax.tree.structure(fresh) == jax.tree.structure(state.params)
    for a, b in zip(
        jax.tree.leaves(fresh["unet"]), jax.tree.leaves(state.params["unet"]), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    deeper = dataclasses.replace(shallow, model={**shallow.model, "blocks": (1, 1, 1, 2)})
    with pytest.raises(ValueError, match="init_encoder_from: .* has encoder"):
        init_state(deeper)  # checked before any weights are initialised
    with pytest.raises(ValueError, match="not both"):
        init_state(dataclasses.replace(shallow, init_from=str(tmp_path / "src")))


def test_a_checkpoint_trained_with_its_own_schedule_samples_with_it(problems, tmp_path):
    """Trained with 50 steps of a linear beta schedule, the checkpoint records that schedule and
    load_planner samples with it; a bad schedule name is refused before training."""
    from dippest_jax.diffusion.schedulers import NoiseSchedule
    from dippest_jax.planning.planner import load_planner

    tc = tiny_train_config(steps=2, buckets=(64,), num_train_timesteps=50, beta_schedule="linear")
    train(tc, tmp_path / "run", problems, progress=False)
    planner = load_planner(tmp_path / "run" / "model")
    assert planner.schedule == NoiseSchedule(50, "linear")
    assert planner.horizon_buckets == (64,)
    img = np.repeat(problems["free"][:1, ..., None].astype(np.uint8) * 255, 3, axis=-1)
    res = planner.plan(img, problems["start"][:1], problems["goal"][:1], jax.random.key(0),
                       scheduler="ddpm", steps=50)  # fmt: skip
    assert res.paths.shape == (1, 64, 2) and np.isfinite(np.asarray(res.paths)).all()
    with pytest.raises(ValueError, match="steps"):  # 100 > the model's 50 training steps
        planner.plan(img, problems["start"][:1], problems["goal"][:1], jax.random.key(0),
                     scheduler="ddpm", steps=100)  # fmt: skip
    with pytest.raises(ValueError, match="beta_schedule"):
        train(tiny_train_config(beta_schedule="cosine"), tmp_path / "bad", problems, progress=False)


def test_an_encoder_warm_start_brings_the_map_reading_head_with_it(tmp_path):
    """init_encoder_from on a map-reading network: the encoder and the local head (same
    LocalConfig but for the sweep count, another image size) come from the checkpoint, the new
    U-Net is fresh; a local head of another config is left fresh."""
    from dippest_jax.io import checkpoint
    from dippest_jax.model import init_params
    from dippest_jax.training.train import init_state

    tc = tiny_train_config()
    local = {"channels": 16, "propagate": 4}
    src_tc = dataclasses.replace(tc, model={**tc.model, "local": local})
    shapes = jax.eval_shape(lambda: init_params(src_tc.model_config(), jax.random.key(0)))
    rng = np.random.default_rng(1)
    src = jax.tree.map(lambda a: rng.normal(size=a.shape).astype(np.float32), shapes)
    checkpoint.save(tmp_path / "src", src_tc.model_config(), src)
    new_model = {**src_tc.model, "down_dims": (16,), "local": {**local, "propagate": 2}}
    shallow = dataclasses.replace(src_tc, model=new_model, init_encoder_from=str(tmp_path / "src"))
    state = init_state(shallow)
    for part in ("encoder", "local"):
        for a, b in zip(
            jax.tree.leaves(src[part]), jax.tree.leaves(state.params[part]), strict=True
        ):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = {**new_model, "local": {"channels": 32, "propagate": 4}}
    state2 = init_state(dataclasses.replace(shallow, model=other))
    fresh = init_params(
        dataclasses.replace(shallow, model=other).model_config(),
        jax.random.fold_in(jax.random.key(tc.seed), 0),
    )
    for a, b in zip(
        jax.tree.leaves(fresh["local"]), jax.tree.leaves(state2.params["local"]), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
