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
