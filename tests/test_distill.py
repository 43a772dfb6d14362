"""Progressive distillation (dippest_jax.training.distill): a few steps of a tiny round lower
its loss, and the student's checkpoint samples with its recorded few-step sampler."""

import jax
import numpy as np
import pytest

from dippest_jax import model as M
from dippest_jax.diffusion.solvers import trailing_spacing
from dippest_jax.io import checkpoint
from dippest_jax.planning.planner import load_planner
from dippest_jax.training.data import make_problems
from dippest_jax.training.distill import DistillConfig, distill, loss_weight
from dippest_jax.training.train import tiny_train_config


def test_the_trailing_grids_nest_and_the_config_checks_its_rounds():
    for s in (2, 4, 8):
        big, small = trailing_spacing(100, 2 * s), trailing_spacing(100, s)
        np.testing.assert_array_equal(big[::2], small)
    assert DistillConfig(teacher_steps=16, student_steps=2).rounds == (8, 4, 2)
    # power grids nest too and put the last step nearer the clean end
    dc = DistillConfig(teacher_steps=8, grid_rho=3.0)
    assert dc.scheduler == "ddim-rho3"
    for s in (2, 4):
        np.testing.assert_array_equal(dc.grid(100, 2 * s)[::2], dc.grid(100, s))
    np.testing.assert_array_equal(dc.grid(100, 2), [99, 12])
    np.testing.assert_array_equal(DistillConfig().grid(100, 2), trailing_spacing(100, 2))
    late = DistillConfig(teacher_steps=8, grid_rho=2.0, grid_start=90)
    assert late.scheduler == "ddim-rho2-t90"
    np.testing.assert_array_equal(late.grid(100, 8), [90, 69, 51, 35, 22, 13, 6, 1])
    np.testing.assert_array_equal(late.grid(100, 8)[::4], late.grid(100, 2))
    with pytest.raises(ValueError, match="grid_rho"):
        DistillConfig(grid_rho=0.5)
    with pytest.raises(ValueError, match="grid_start"):
        DistillConfig(grid_start=-1)
    with pytest.raises(ValueError, match="repeat timesteps"):
        DistillConfig(teacher_steps=64, grid_rho=3.0).grid(100, 64)
    with pytest.raises(ValueError, match="student_steps"):
        DistillConfig(teacher_steps=12, student_steps=2)
    with pytest.raises(ValueError, match="teacher_steps"):
        DistillConfig(teacher_steps=2, student_steps=2)
    with pytest.raises(ValueError, match="weighting"):
        DistillConfig(weighting="x0")
    with pytest.raises(ValueError, match="prediction"):
        DistillConfig(prediction="x0")
    assert DistillConfig().prediction == "v_prediction"
    # truncated SNR weighs the clean-path error at least 1 (4e6 times the noise estimate's at
    # the noisiest step, SNR 2.4e-7); "snr" weighs it by SNR, the noise estimate's error
    snr = np.array([2.4e-7, 0.5, 1.0, 40.0])
    np.testing.assert_allclose(loss_weight(snr), [1.0, 1.0, 1.0, 40.0])
    np.testing.assert_allclose(loss_weight(snr, "snr"), snr)


def test_a_distilled_student_lowers_its_loss_and_samples_in_two_steps(tmp_path):
    tc = tiny_train_config(buckets=(64,))
    cfg = tc.model_config()
    params = M.init_params(cfg, jax.random.key(0))
    sched = {"num_train_timesteps": 100, "horizon_buckets": [64]}
    meta = {"train_config": tc.to_dict(), "schedule": sched, "guidance": {"scale": 1.5}}
    checkpoint.save(tmp_path / "teacher", cfg, params, metadata=meta)
    problems = make_problems(0, 48, chunk=64)
    dc = DistillConfig(teacher_steps=4, student_steps=2, steps_per_round=40, batch_size=8,
                       lr=1e-3, log_every=10)  # fmt: skip
    rec = distill(tmp_path / "teacher", tmp_path / "student", dc, problems=problems, progress=None)
    log = rec["rounds"][0]["log"]
    assert [r["step"] for r in log] == [10, 20, 30, 40]
    assert log[-1]["loss"] < log[0]["loss"]
    planner = load_planner(tmp_path / "student")
    _, side = checkpoint.load_config(tmp_path / "student")
    assert side["metadata"]["sampler"] == {"scheduler": "ddim-trailing", "steps": 2}
    # the student predicts v and says so; its planner samples with that schedule
    assert side["metadata"]["schedule"]["prediction_type"] == "v_prediction"
    assert planner.schedule.prediction_type == "v_prediction"
    assert side["metadata"]["guidance"] == {"scale": 1.5}  # the teacher's, kept
    assert planner.horizon_buckets == (64,)
    img = np.repeat(problems["free"][:2, ..., None].astype(np.uint8) * 255, 3, axis=-1)
    res = planner.plan(img, problems["start"][:2], problems["goal"][:2], jax.random.key(1),
                       scheduler="ddim-trailing", steps=2, num_samples=2, guidance=0.0)  # fmt: skip
    assert res.samples.shape == (2, 2, 64, 2) and np.isfinite(np.asarray(res.samples)).all()
