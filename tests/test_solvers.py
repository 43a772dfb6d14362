"""Step rules (dippest_jax.diffusion.solvers): DPM-Solver++ (2M) equals diffusers'
DPMSolverMultistepScheduler on fixed inputs, DDPM and DDIM are two instances of the same
interface, a user-defined rule runs through the unchanged sampler, and step sweeps share noise."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from dippest_jax.diffusion.sampler import SamplerConfig, sample
from dippest_jax.diffusion.schedulers import ddim_step, ddpm_step, make_ddim, make_ddpm
from dippest_jax.diffusion.solvers import (
    Solver,
    ddim,
    ddpm,
    dpm_solver_pp_2m,
    get_solver,
    solver_state,
)
from tests.helpers import random_problem


@pytest.mark.parametrize("steps", [1, 2, 5, 10, 20])
def test_dpm_solver_pp_equals_diffusers(steps):
    from diffusers import DPMSolverMultistepScheduler

    ref = DPMSolverMultistepScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2")
    ref.set_timesteps(steps)
    sol = dpm_solver_pp_2m(clip=False)  # diffusers does not clip the clean-sample estimate
    st = solver_state(sol, steps, 100, "squaredcos_cap_v2", clip_sample=False)
    np.testing.assert_array_equal(np.asarray(st.timesteps), ref.timesteps.numpy())
    rng = np.random.default_rng(steps)
    x = rng.normal(size=(3, 16, 2)).astype(np.float32)
    xt, xj, carry = torch.tensor(x), jnp.asarray(x), sol.init_carry(jnp.asarray(x))
    step = jax.jit(lambda c, i, x, e: sol.apply(st, c, i, x, e, None))
    for i, t in enumerate(ref.timesteps):
        eps = (0.3 * rng.normal(size=x.shape)).astype(np.float32)
        xt = ref.step(torch.tensor(eps), t, xt).prev_sample
        xj, carry = step(carry, jnp.int32(i), xj, jnp.asarray(eps))
        got, want = np.asarray(xj), xt.numpy()
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-5 * np.abs(want).max())


def test_ddpm_and_ddim_are_instances_of_the_interface():
    x, eps, z = (jax.random.normal(k, (8, 2)) for k in jax.random.split(jax.random.key(0), 3))
    cases = (
        (ddpm(), make_ddpm(num_inference_steps=10), lambda s, e, t, x, z: ddpm_step(s, e, t, x, z)),
        (ddim(), make_ddim(num_inference_steps=10), lambda s, e, t, x, z: ddim_step(s, e, t, x)),
        (ddim(0.5), make_ddim(num_inference_steps=10),
         lambda s, e, t, x, z: ddim_step(s, e, t, x, 0.5, z)),
    )  # fmt: skip
    for sol, ref_state, ref in cases:
        st = solver_state(sol, 10)
        np.testing.assert_array_equal(np.asarray(st.timesteps), np.asarray(ref_state.timesteps))
        for i, t in enumerate(np.asarray(st.timesteps)):
            got, _ = sol.apply(st, None, i, x, eps, z if sol.draws_noise else None)
            want = ref(ref_state, eps, int(t), x, z)
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6, atol=1e-6)
    assert get_solver("ddim", 0.5).draws_noise and not get_solver("ddim").draws_noise
    with pytest.raises(ValueError, match="scheduler"):
        get_solver("euler")
    # DDIM on a power grid by name: the same DDIM step, its timesteps denser near the end
    rho = get_solver("ddim-rho3")
    assert rho.name == "ddim-rho3" and rho.linear
    np.testing.assert_array_equal(np.asarray(solver_state(rho, 4).timesteps), [99, 42, 12, 2])
    late = get_solver("ddim-rho2-t90")
    np.testing.assert_array_equal(np.asarray(solver_state(late, 2).timesteps), [90, 22])
    for bad in ("ddim-rho0.5", "ddim-rhox", "ddim-rho2-t0", "ddim-rho2-t"):
        with pytest.raises(ValueError, match="ddim-rho"):
            get_solver(bad)
    with pytest.raises(ValueError, match="step function or a table"):
        Solver("empty")


def _euler_rule() -> Solver:
    """The docs' example of a user-defined step rule: deterministic Euler steps of the
    probability-flow ODE in sigma, trailing timesteps."""
    import numpy as np

    def spacing(n_train, steps):
        return np.round(np.linspace(n_train - 1, 0, steps)).astype(np.int32)

    def step(sched, carry, i, x, eps, noise):
        acp, ts = sched.alphas_cumprod, sched.timesteps
        a = acp[ts[i]]
        a_next = jnp.where(i + 1 < ts.shape[0], acp[ts[jnp.minimum(i + 1, ts.shape[0] - 1)]], 1.0)
        x0 = jnp.clip((x - jnp.sqrt(1 - a) * eps) / jnp.sqrt(a), -1, 1)
        return jnp.sqrt(a_next) * x0 + jnp.sqrt(1 - a_next) * eps, carry

    return Solver("euler", spacing, step)


def test_a_user_defined_rule_and_dpm_solver_run_through_the_sampler(tiny, rng):
    cfg, params = tiny
    img, s, g = (jnp.asarray(a) for a in random_problem(rng, 2)[:3])
    keys = jax.random.split(jax.random.key(4), 2)
    for sched in ("dpm++2m", _euler_rule()):
        scfg = SamplerConfig(sched, steps=4, horizon=16, num_samples=2, inpaint=True)
        out = np.asarray(jax.jit(lambda p, i, a, b, k, c=scfg: sample(cfg, c, p, i, a, b, k))(
            params, img, s, g, keys))  # fmt: skip
        assert out.shape == (2, 2, 16, 2) and np.isfinite(out).all()
        np.testing.assert_allclose(out[:, :, 0], np.broadcast_to(s[:, None], (2, 2, 2)), atol=1e-6)
        np.testing.assert_allclose(out[:, :, -1], np.broadcast_to(g[:, None], (2, 2, 2)), atol=1e-6)
        # one problem alone gives what it gave in the batch
        one = np.asarray(sample(cfg, scfg, params, img[:1], s[:1], g[:1], keys[:1]))
        np.testing.assert_allclose(one[0], out[0], atol=1e-5)
    with pytest.raises(ValueError, match="eta"):
        sample(cfg, SamplerConfig("dpm++2m", 4, 16, eta=0.5), params, img, s, g, keys)


def test_a_step_sweep_shares_problems_and_noise(tiny, rng):
    from dippest_jax.planning.planner import Planner, sweep_steps

    cfg, params = tiny
    planner = Planner(cfg, params, "tiny", (16,))
    img = (rng.random((2, 32, 32, 3)) * 255).astype(np.uint8)
    s, g = np.float32([[2, 2], [3, 28]]), np.float32([[28, 28], [29, 4]])
    res = sweep_steps(planner, img, s, g, jax.random.key(0), (1, 3), horizon=16)
    assert sorted(res) == [1, 3]
    again = planner.plan(img, s, g, jax.random.key(0), steps=3, horizon=16)
    np.testing.assert_array_equal(np.asarray(res[3].paths), np.asarray(again.paths))
    with pytest.raises(ValueError, match="counts"):
        sweep_steps(planner, img, s, g, jax.random.key(0), (0,))


def test_warm_start_runs_the_last_steps_from_noised_paths(tiny, rng):
    """``warm_steps``: init paths noised to the timestep that many steps before the end, then
    only those steps; warm_steps = steps (or None) is the cold start, init paths ignored; a
    warm start from the cold start's own result lands close to it."""
    cfg, params = tiny
    img, s, g = (jnp.asarray(a) for a in random_problem(rng, 2)[:3])
    keys = jax.random.split(jax.random.key(8), 2)
    init = jax.random.normal(jax.random.key(9), (2, 2, 16, 2))
    from dippest_jax.diffusion.sampler import sample_from_cond
    from dippest_jax.model import encode_problem

    cond, _ = encode_problem(cfg, params, img, s, g)
    for sched in ("ddim", "dpm++2m"):
        cold_cfg = SamplerConfig(sched, steps=6, horizon=16, num_samples=2, inpaint=True)
        cold = np.asarray(sample(cfg, cold_cfg, params, img, s, g, keys))
        run = lambda c, p: np.asarray(
            sample_from_cond(cfg, c, params, cond, s, g, keys, init_paths=p)
        )
        full = run(cold_cfg.replace(warm_steps=6), init)
        np.testing.assert_array_equal(full, cold)  # k0 = all steps: the cold start
        np.testing.assert_array_equal(run(cold_cfg, init), cold)  # None: the cold start
        warm = run(cold_cfg.replace(warm_steps=2), jnp.asarray(cold))
        assert warm.shape == cold.shape and np.isfinite(warm).all()
        assert not np.allclose(warm, cold) and np.abs(warm - cold).mean() < 0.5
    with pytest.raises(ValueError, match="warm_steps"):
        sample(cfg, SamplerConfig(steps=4, horizon=16, warm_steps=0), params, img, s, g, keys)
    with pytest.raises(ValueError, match="init_paths"):
        sample_from_cond(cfg, cold_cfg, params, cond, s, g, keys, init_paths=init[:, :1])
