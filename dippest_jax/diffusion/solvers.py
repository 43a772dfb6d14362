"""Reverse-process step rules: the part of sampling a user swaps, without touching the network
or the loop.

A :class:`Solver` is a timestep spacing plus a pure step function. The sampler's one loop
(:func:`dippest_jax.diffusion.sampler.denoise_loop`) calls the network for eps at each of the
solver's timesteps and hands it to ``step``, which returns the next x_t and the solver's carry
(what a multistep rule remembers, e.g. the previous clean-path estimate). DDPM and DDIM are two
instances whose steps are linear in (x0, x_t, eps, z): they also give the coefficient table
(:func:`dippest_jax.diffusion.schedulers.coefficient_table`) that the fused Pallas tail kernel
applies. DPM-Solver++ (2M) is a multistep instance (Lu et al. 2022, arXiv 2211.01095), equal to
diffusers' ``DPMSolverMultistepScheduler`` with its defaults (``tests/test_solvers.py``).

A user-defined rule is a ``Solver(name, spacing, step)``; ``docs/library.md`` has a ten-line
example.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from dippest_jax.diffusion.schedulers import (
    SchedulerState,
    apply_step,
    make_betas,
    step_coefficients,
    x0_estimate,
)


def leading_spacing(num_train_timesteps: int, steps: int) -> np.ndarray:
    """diffusers' "leading" spacing (DDPM, DDIM): 0, r, 2r, ... with r = N // steps, descending."""
    ratio = num_train_timesteps // steps
    return (np.arange(steps) * ratio).round()[::-1].astype(np.int32)


def trailing_spacing(num_train_timesteps: int, steps: int) -> np.ndarray:
    """diffusers' "trailing" spacing: N - 1, N - 1 - N / steps, ... (rounded), descending. The
    grids nest (steps / 2's timesteps are every other one of steps'), which progressive
    distillation needs (:mod:`dippest_jax.training.distill`)."""
    t = np.arange(num_train_timesteps, 0, -num_train_timesteps / steps).round() - 1
    return t.astype(np.int32)


def power_spacing(rho: float, start: int | None = None) -> Callable[[int, int], np.ndarray]:
    """A spacing dense near the end: t_i = round(t0 (1 - i / steps) ** rho), i = 0 .. steps - 1,
    t0 = ``start`` (default N - 1). rho = 1 and t0 = N - 1: about "trailing"; rho > 1 moves the
    steps towards the clean end, as Karras et al.'s rho spacing (arXiv 2206.00364, Eq. 5); a
    t0 below N - 1 takes the initial noise as x at t0, as diffusers' "leading" grids do (DDIM-10
    starts at t = 90), which spares the first step the clean-path estimate's 1 / sqrt(alpha-bar)
    ~ 2,000 at t = 99. The grids nest as the trailing ones do (steps / 2's timesteps are every
    other one of steps'), so progressive distillation can use them (``DistillConfig.grid_rho``,
    ``grid_start``)."""
    if not (isinstance(rho, int | float) and np.isfinite(rho) and rho >= 1):
        raise ValueError(f"rho: expected a number >= 1, got {rho!r}")
    if start is not None and not (isinstance(start, int) and start >= 1):
        raise ValueError(f"start: expected a timestep >= 1, got {start!r}")

    def spacing(num_train_timesteps: int, steps: int) -> np.ndarray:
        t0 = num_train_timesteps - 1 if start is None else start
        if t0 >= num_train_timesteps:
            raise ValueError(f"start: expected a timestep < {num_train_timesteps}, got {t0}")
        u = np.arange(steps) / steps
        t = np.round(t0 * (1.0 - u) ** rho).astype(np.int32)
        if steps > 1 and np.any(np.diff(t) >= 0):
            raise ValueError(
                f"steps: {steps} steps with rho {rho:g} repeat timesteps ({t.tolist()}); "
                "expected fewer steps or a smaller rho"
            )
        return t

    return spacing


def next_timesteps(ts):
    """[S] the step each of the descending timesteps ``ts`` goes to (-1: the end)."""
    return jnp.concatenate([ts[1:], jnp.full((1,), -1, ts.dtype)])


def linspace_spacing(num_train_timesteps: int, steps: int) -> np.ndarray:
    """diffusers' "linspace" spacing (DPM-Solver's default): steps + 1 points evenly over
    [0, N - 1], rounded, descending, the last (0) dropped."""
    t = np.linspace(0, num_train_timesteps - 1, steps + 1).round()[::-1][:-1]
    return t.astype(np.int32).copy()


@dataclass(frozen=True)
class Solver:
    """A step rule. ``spacing(num_train_timesteps, steps)`` -> the timesteps [steps], descending.
    ``step(sched, carry, i, x_t, eps, noise)`` -> (x_prev, carry): step ``i`` (0-based) from
    ``sched.timesteps[i]``; ``carry`` starts as ``init(x_t)`` (default: ``None``); ``noise`` is a
    standard-normal draw of x_t's shape when ``draws_noise``, else None. ``table(sched)`` -> [S, 6]
    for rules linear in (x0, x_t, eps, z) (then ``step`` may be left None and the fused tail
    kernel can run them). Everything is traced under jit: use ``jnp`` and index with ``i``."""

    name: str
    spacing: Callable[[int, int], np.ndarray] = leading_spacing
    step: Callable | None = None
    init: Callable | None = None
    draws_noise: bool = False
    table: Callable | None = None

    def __post_init__(self):
        if self.step is None and self.table is None:
            raise ValueError(f"solver {self.name!r}: give a step function or a table")

    @property
    def linear(self) -> bool:
        return self.table is not None

    def init_carry(self, x):
        return None if self.init is None else self.init(x)

    def apply(self, sched: SchedulerState, carry, i, x, eps, noise, coef=None):
        """One step: the table row ``coef[i]`` for linear rules, else ``step``."""
        if self.step is None:
            row = coef[i] if coef is not None else self.table(sched)[i]
            return apply_step(sched, row, eps, x, noise), carry
        return self.step(sched, carry, i, x, eps, noise)


def ddpm() -> Solver:
    """Ancestral DDPM (variance "fixed_small"), diffusers' ``DDPMScheduler``."""
    return Solver(
        "ddpm",
        leading_spacing,
        draws_noise=True,
        table=lambda s: step_coefficients(s, s.timesteps, "ddpm", 0.0, next_timesteps(s.timesteps)),
    )


def ddim(eta: float = 0.0, spacing=leading_spacing, name: str | None = None) -> Solver:
    """DDIM (``eta`` > 0 adds noise), diffusers' ``DDIMScheduler``; each step goes to the next
    of ``spacing``'s timesteps (the end after the last)."""
    name = name or "ddim" + ("" if spacing is leading_spacing else "-trailing")
    return Solver(
        name if eta == 0 else f"{name}-eta{eta:g}",
        spacing,
        draws_noise=eta > 0,
        table=lambda s: step_coefficients(s, s.timesteps, "ddim", eta, next_timesteps(s.timesteps)),
    )


def ddim_trailing() -> Solver:
    """DDIM on "trailing" timesteps: what progressively distilled students sample with."""
    return ddim(0.0, trailing_spacing)


def ddim_power(rho: float, start: int | None = None) -> Solver:
    """DDIM on :func:`power_spacing` timesteps, named "ddim-rho<rho>" or, with ``start``,
    "ddim-rho<rho>-t<start>" (e.g. "ddim-rho3", "ddim-rho2-t90"): what a student distilled with
    ``DistillConfig(grid_rho=rho, grid_start=start)`` samples with."""
    name = f"ddim-rho{rho:g}" + ("" if start is None else f"-t{start}")
    return ddim(0.0, power_spacing(rho, start), name=name)


POWER_NAME = re.compile(r"ddim-rho(\d+(?:\.\d+)?)(?:-t(\d+))?")


def _alpha_sigma(sig):
    a = 1.0 / jnp.sqrt(sig**2 + 1.0)
    return a, sig * a


def _dpmpp_2m_step(sched: SchedulerState, carry, i, x, eps, noise):
    """DPM-Solver++ (2M, midpoint), diffusers' defaults: first order at the first step and at
    the last (to sigma 0, where it returns the clean-path estimate), second order between."""
    acp, ts = sched.alphas_cumprod, sched.timesteps
    n = ts.shape[0]
    sigma = lambda t: jnp.sqrt((1.0 - acp[t]) / acp[t])
    nxt = ts[jnp.minimum(i + 1, n - 1)]
    a_t, s_t = _alpha_sigma(jnp.where(i + 1 < n, sigma(nxt), 0.0))
    a_s, s_s = _alpha_sigma(sigma(ts[i]))
    x0 = (x - s_s * eps) / a_s
    if sched.clip_sample:
        x0 = jnp.clip(x0, -sched.clip_sample_range, sched.clip_sample_range)
    lam_t, lam_s = jnp.log(a_t) - jnp.log(s_t), jnp.log(a_s) - jnp.log(s_s)
    h = lam_t - lam_s
    k = a_t * (jnp.exp(-h) - 1.0)
    first = (s_t / s_s) * x - k * x0
    prev_x0, lam_prev, has_prev = carry
    r0 = (lam_s - lam_prev) / h
    second = first - 0.5 * k * (x0 - prev_x0) / r0
    use_second = has_prev & (i < n - 1)  # the first step taken (any index) is first order
    return jnp.where(use_second, second, first), (x0, lam_s, jnp.bool_(True))


def dpm_solver_pp_2m(clip: bool | None = None) -> Solver:
    """DPM-Solver++ (2M) with "linspace" timesteps. ``clip``: clip the clean-path estimate to
    [-1, 1] as the other rules do; None: as the noise schedule says (``clip_sample``: True for
    this project's checkpoints, whose clean paths lie in [-1, 1]); False equals diffusers, which
    does not clip."""

    def step(sched, carry, i, x, eps, noise):
        sched = sched if clip is None else sched.replace(clip_sample=clip)
        return _dpmpp_2m_step(sched, carry, i, x, eps, noise)

    return Solver(
        "dpm++2m" + ("" if clip is None else f"-clip{int(clip)}"),
        linspace_spacing,
        step=step,
        init=lambda x: (jnp.zeros_like(x), jnp.float32(0.0), jnp.bool_(False)),
    )


SOLVERS = {
    "ddpm": ddpm,
    "ddim": ddim,
    "ddim-trailing": ddim_trailing,
    "dpm++2m": dpm_solver_pp_2m,
}


def get_solver(scheduler: str | Solver, eta: float = 0.0) -> Solver:
    """A :class:`Solver` from a name ("ddpm", "ddim", "ddim-trailing", "dpm++2m", "ddim-rho3")
    or itself."""
    if isinstance(scheduler, Solver):
        return scheduler
    if scheduler == "ddim":
        return ddim(eta)
    if scheduler in SOLVERS:
        return SOLVERS[scheduler]()
    m = POWER_NAME.fullmatch(scheduler) if isinstance(scheduler, str) else None
    if m and float(m.group(1)) >= 1 and (m.group(2) is None or int(m.group(2)) >= 1):
        return ddim_power(float(m.group(1)), None if m.group(2) is None else int(m.group(2)))
    raise ValueError(
        f"scheduler: expected one of {tuple(SOLVERS)}, 'ddim-rho<rho >= 1>[-t<start>]' (e.g. "
        f"'ddim-rho3', 'ddim-rho2-t90') or a dippest_jax.diffusion.solvers.Solver, "
        f"got {scheduler!r}"
    )


def solver_state(
    solver: Solver,
    steps: int,
    num_train_timesteps: int = 100,
    beta_schedule: str = "squaredcos_cap_v2",
    clip_sample: bool = True,
) -> SchedulerState:
    """The schedule tables and ``solver``'s timesteps for ``steps`` inference steps."""
    if not isinstance(steps, int) or not 1 <= steps <= num_train_timesteps:
        raise ValueError(f"steps: expected an int in [1, {num_train_timesteps}], got {steps!r}")
    betas = make_betas(num_train_timesteps, beta_schedule)
    acp = np.cumprod(1.0 - betas, dtype=np.float32)
    ts = np.asarray(solver.spacing(num_train_timesteps, steps), np.int32)
    if ts.shape != (steps,) or np.any(ts < 0) or np.any(ts >= num_train_timesteps):
        raise ValueError(
            f"solver {solver.name!r}: spacing gave timesteps {ts.tolist()}; expected {steps} "
            f"ints in [0, {num_train_timesteps - 1}]"
        )
    return SchedulerState(
        betas=jnp.asarray(betas),
        alphas_cumprod=jnp.asarray(acp),
        timesteps=jnp.asarray(ts),
        num_train_timesteps=num_train_timesteps,
        num_inference_steps=steps,
        clip_sample=clip_sample,
    )


__all__ = [
    "SOLVERS",
    "Solver",
    "ddim_power",
    "power_spacing",
    "ddim",
    "ddpm",
    "dpm_solver_pp_2m",
    "get_solver",
    "leading_spacing",
    "linspace_spacing",
    "next_timesteps",
    "trailing_spacing",
    "solver_state",
    "x0_estimate",
]
