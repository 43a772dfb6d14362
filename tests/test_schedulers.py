"""Scheduler parity with diffusers' DDPMScheduler / DDIMScheduler."""

import diffusers.schedulers.scheduling_ddpm as ddpm_mod
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from diffusers import DDIMScheduler, DDPMScheduler

from dippest_jax.diffusion import schedulers as S

SCHEDULES = ["squaredcos_cap_v2", "linear"]


@pytest.mark.parametrize("beta_schedule", SCHEDULES)
def test_tables_match_diffusers(beta_schedule):
    ref = DDPMScheduler(num_train_timesteps=100, beta_schedule=beta_schedule)
    s = S.make_ddpm(100, beta_schedule)
    np.testing.assert_allclose(np.asarray(s.betas), ref.betas.numpy(), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.asarray(s.alphas_cumprod), ref.alphas_cumprod.numpy(), rtol=1e-6)


@pytest.mark.parametrize("beta_schedule", SCHEDULES)
@pytest.mark.parametrize("steps", [100, 20])
def test_ddpm_trajectory_matches_diffusers(beta_schedule, steps, rng, monkeypatch):
    ref = DDPMScheduler(num_train_timesteps=100, beta_schedule=beta_schedule, clip_sample=True)
    ref.set_timesteps(steps)
    s = S.make_ddpm(100, beta_schedule, clip_sample=True, num_inference_steps=steps)
    np.testing.assert_array_equal(np.asarray(s.timesteps), ref.timesteps.numpy())
    x = rng.normal(size=(3, 16, 2)).astype(np.float32)
    for t in ref.timesteps:
        # scaled eps so that x0 clipping is exercised on some entries and not others
        eps = (0.8 * rng.normal(size=x.shape)).astype(np.float32)
        noise = rng.normal(size=x.shape).astype(np.float32)
        monkeypatch.setattr(ddpm_mod, "randn_tensor", lambda *a, _n=noise, **k: torch.tensor(_n))
        want = ref.step(torch.tensor(eps), t, torch.tensor(x)).prev_sample.numpy()
        got = S.ddpm_step(s, jnp.asarray(eps), int(t), jnp.asarray(x), jnp.asarray(noise))
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)
        x = want


@pytest.mark.parametrize("beta_schedule", SCHEDULES)
@pytest.mark.parametrize("steps", [5, 10, 25])
@pytest.mark.parametrize("eta", [0.0, 0.7])
def test_ddim_trajectory_matches_diffusers(beta_schedule, steps, eta, rng):
    ref = DDIMScheduler(
        num_train_timesteps=100,
        beta_schedule=beta_schedule,
        clip_sample=True,
        set_alpha_to_one=True,
        steps_offset=0,
    )
    ref.set_timesteps(steps)
    s = S.make_ddim(100, beta_schedule, clip_sample=True, num_inference_steps=steps)
    np.testing.assert_array_equal(np.asarray(s.timesteps), ref.timesteps.numpy())
    x = rng.normal(size=(3, 16, 2)).astype(np.float32)
    for t in ref.timesteps:
        eps = (0.8 * rng.normal(size=x.shape)).astype(np.float32)
        noise = rng.normal(size=x.shape).astype(np.float32)
        want = ref.step(
            torch.tensor(eps), t, torch.tensor(x), eta=eta, variance_noise=torch.tensor(noise)
        ).prev_sample.numpy()
        got = S.ddim_step(s, jnp.asarray(eps), int(t), jnp.asarray(x), eta, jnp.asarray(noise))
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)
        x = want


@pytest.mark.parametrize("spacing", ["leading", "trailing"])
def test_a_v_predicting_network_steps_as_in_diffusers(spacing, rng):
    """A v output turned into the noise estimate (eps_from_output) gives diffusers' DDIM step
    for prediction_type="v_prediction", the noisiest trailing step (t = 99, alpha 5e-4)
    included."""
    ref = DDIMScheduler(
        num_train_timesteps=100,
        beta_schedule="squaredcos_cap_v2",
        clip_sample=True,
        set_alpha_to_one=True,
        steps_offset=0,
        prediction_type="v_prediction",
        timestep_spacing=spacing,
    )
    ref.set_timesteps(4)
    s = S.make_ddim(100, clip_sample=True, num_inference_steps=4)
    x = rng.normal(size=(3, 16, 2)).astype(np.float32)
    for t in ref.timesteps:
        v = (0.8 * rng.normal(size=x.shape)).astype(np.float32)
        want = ref.step(torch.tensor(v), t, torch.tensor(x)).prev_sample.numpy()
        ti = int(t)
        eps = S.eps_from_output("v_prediction", s.alphas_cumprod[ti], jnp.asarray(x), v)
        got = S.ddim_step(s, eps, ti, jnp.asarray(x))  # prev t: ti - 25 on either grid
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-4)
        x = want
    # the three forms agree: v of (x0, eps), x0 back from v, eps from v
    x0 = rng.uniform(-1, 1, (8, 2)).astype(np.float32)
    n = rng.normal(size=x0.shape).astype(np.float32)
    a = s.alphas_cumprod[40]
    x_t = np.sqrt(a) * x0 + np.sqrt(1 - a) * n
    v = S.v_target(a, x0, n)
    np.testing.assert_allclose(np.asarray(S.x0_from_v(a, x_t, v)), x0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(S.eps_from_output("v_prediction", a, x_t, v)), n,
                               atol=1e-5)  # fmt: skip
    assert S.eps_from_output("epsilon", a, x_t, n) is n
    with pytest.raises(ValueError, match="prediction_type"):
        S.eps_from_output("sample", a, x_t, n)
    assert S.NoiseSchedule(prediction_type="v_prediction").prediction_type == "v_prediction"


def test_add_noise_matches_diffusers(rng):
    ref = DDPMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2")
    s = S.make_ddpm(100)
    x0 = rng.uniform(-1, 1, (4, 8, 2)).astype(np.float32)
    n = rng.normal(size=x0.shape).astype(np.float32)
    t = np.array([0, 17, 63, 99])
    want = ref.add_noise(torch.tensor(x0), torch.tensor(n), torch.tensor(t)).numpy()
    got = S.add_noise(s, jnp.asarray(x0), jnp.asarray(n), jnp.asarray(t))
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-6)


def test_bad_arguments():
    with pytest.raises(ValueError, match="beta_schedule"):
        S.make_ddpm(100, "cosine")
    with pytest.raises(ValueError, match="num_inference_steps"):
        S.make_ddim(100, num_inference_steps=101)
    with pytest.raises(ValueError, match="noise: required"):
        S.ddim_step(S.make_ddim(), jnp.zeros(2), 90, jnp.zeros(2), eta=0.5)
