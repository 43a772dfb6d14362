"""DDPM and DDIM schedulers as pure functions over a small state pytree.

Numerically equal to diffusers' ``DDPMScheduler`` (variance_type="fixed_small",
prediction_type="epsilon") and ``DDIMScheduler`` (set_alpha_to_one=True, steps_offset=0,
timestep_spacing="leading"); ``tests/test_schedulers.py`` checks both. The reverse update is the
paper's eq. (1), A^{k-1} = alpha (A^k - gamma eps_theta(O, A^k, k) + N(0, sigma^2 I)), with
alpha, gamma, sigma given by the schedule below.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import flax.struct
import jax.numpy as jnp
import numpy as np

BETA_SCHEDULES = ("linear", "scaled_linear", "squaredcos_cap_v2")
PREDICTION_TYPES = ("epsilon", "v_prediction")


@dataclass(frozen=True)
class NoiseSchedule:
    """The training noise schedule a network belongs with; the defaults are the paper's
    (arXiv 2405.19232, Sec. III: Diffusion Policy's 100 squared-cosine steps, clipped x0, noise
    prediction). Checkpoints record it (``metadata.schedule``) and the planners sample with it.
    ``prediction_type`` "v_prediction": the network predicts v = alpha eps - sigma x0 (a
    progressively distilled student, :mod:`dippest_jax.training.distill`); the sampler turns
    it into the noise estimate the step rules take (:func:`eps_from_output`)."""

    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    prediction_type: str = "epsilon"

    def __post_init__(self):
        n = self.num_train_timesteps
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"num_train_timesteps: expected an int >= 1, got {n!r}")
        if self.beta_schedule not in BETA_SCHEDULES:
            raise ValueError(
                f"beta_schedule: expected one of {BETA_SCHEDULES}, got {self.beta_schedule!r}"
            )
        if not isinstance(self.clip_sample, bool):
            raise ValueError(f"clip_sample: expected a bool, got {self.clip_sample!r}")
        if self.prediction_type not in PREDICTION_TYPES:
            raise ValueError(
                f"prediction_type: expected one of {PREDICTION_TYPES} (noise prediction, the "
                f"paper's; or v, a distilled student's), got {self.prediction_type!r}"
            )

    @classmethod
    def from_record(cls, record: dict) -> NoiseSchedule:
        """From a checkpoint's ``schedule`` record (keys beyond the schedule's, such as
        ``horizon_buckets``, are ignored; missing ones take the paper's values)."""
        if not isinstance(record, dict):
            raise TypeError(f"schedule: expected a dict of NoiseSchedule fields, got {record!r}")
        names = cls.__dataclass_fields__
        return cls(**{k: v for k, v in record.items() if k in names})

    def to_record(self) -> dict:
        return asdict(self)


@flax.struct.dataclass
class SchedulerState:
    """betas, alphas_cumprod: [N] float32; timesteps: [n] int32 inference steps, descending."""

    betas: jnp.ndarray
    alphas_cumprod: jnp.ndarray
    timesteps: jnp.ndarray
    num_train_timesteps: int = flax.struct.field(pytree_node=False)
    num_inference_steps: int = flax.struct.field(pytree_node=False)
    clip_sample: bool = flax.struct.field(pytree_node=False, default=True)
    clip_sample_range: float = flax.struct.field(pytree_node=False, default=1.0)
    final_alpha_cumprod: float = flax.struct.field(pytree_node=False, default=1.0)

    @property
    def step_ratio(self) -> int:
        return self.num_train_timesteps // self.num_inference_steps


def make_betas(
    num_train_timesteps: int, beta_schedule: str, beta_start: float = 1e-4, beta_end: float = 0.02
) -> np.ndarray:
    """[N] float32 betas, computed as diffusers computes them."""
    n = num_train_timesteps
    if beta_schedule == "linear":
        return np.linspace(beta_start, beta_end, n, dtype=np.float32)
    if beta_schedule == "scaled_linear":
        return (np.linspace(beta_start**0.5, beta_end**0.5, n, dtype=np.float32) ** 2).astype(
            np.float32
        )
    if beta_schedule == "squaredcos_cap_v2":
        alpha_bar = lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
        b = [min(1 - alpha_bar((i + 1) / n) / alpha_bar(i / n), 0.999) for i in range(n)]
        return np.asarray(b, dtype=np.float32)
    raise ValueError(f"beta_schedule: expected one of {BETA_SCHEDULES}, got {beta_schedule!r}")


def _make(num_train_timesteps, beta_schedule, beta_start, beta_end, n_inf, **kw) -> SchedulerState:
    if not isinstance(num_train_timesteps, int) or num_train_timesteps < 1:
        raise ValueError(f"num_train_timesteps: expected an int >= 1, got {num_train_timesteps!r}")
    n_inf = num_train_timesteps if n_inf is None else n_inf
    if not isinstance(n_inf, int) or not 1 <= n_inf <= num_train_timesteps:
        raise ValueError(
            f"num_inference_steps: expected an int in [1, {num_train_timesteps}], got {n_inf!r}"
        )
    betas = make_betas(num_train_timesteps, beta_schedule, beta_start, beta_end)
    # cumulative product in float32, as torch.cumprod on a float32 tensor
    alphas_cumprod = np.cumprod(1.0 - betas, dtype=np.float32)
    ratio = num_train_timesteps // n_inf
    timesteps = (np.arange(n_inf) * ratio).round()[::-1].astype(np.int32)  # "leading" spacing
    return SchedulerState(
        betas=jnp.asarray(betas),
        alphas_cumprod=jnp.asarray(alphas_cumprod),
        timesteps=jnp.asarray(timesteps.copy()),
        num_train_timesteps=num_train_timesteps,
        num_inference_steps=n_inf,
        **kw,
    )


def make_ddpm(
    num_train_timesteps: int = 100,
    beta_schedule: str = "squaredcos_cap_v2",
    clip_sample: bool = True,
    num_inference_steps: int | None = None,
    beta_start: float = 1e-4,
    beta_end: float = 0.02,
    clip_sample_range: float = 1.0,
) -> SchedulerState:
    """DDPM; ``num_inference_steps`` None = every training step (plain ancestral sampling)."""
    return _make(
        num_train_timesteps,
        beta_schedule,
        beta_start,
        beta_end,
        num_inference_steps,
        clip_sample=clip_sample,
        clip_sample_range=clip_sample_range,
    )


def make_ddim(
    num_train_timesteps: int = 100,
    beta_schedule: str = "squaredcos_cap_v2",
    clip_sample: bool = True,
    num_inference_steps: int = 10,
    beta_start: float = 1e-4,
    beta_end: float = 0.02,
    clip_sample_range: float = 1.0,
    set_alpha_to_one: bool = True,
) -> SchedulerState:
    """DDIM: the DDPM tables and timesteps; set_alpha_to_one fixes the value used before step 0."""
    state = make_ddpm(
        num_train_timesteps,
        beta_schedule,
        clip_sample,
        num_inference_steps,
        beta_start,
        beta_end,
        clip_sample_range,
    )
    final = 1.0 if set_alpha_to_one else float(state.alphas_cumprod[0])
    return state.replace(final_alpha_cumprod=final)


def alphas_at(state: SchedulerState, t, t_prev=None):
    """(alphas_cumprod at step t, at the step the update goes to): the a_t and a_prev of the
    coefficients below. ``t_prev``: the step it goes to (default t - step_ratio, the "leading"
    grid's; < 0: the end, alpha-bar 1)."""
    prev_t = t - state.step_ratio if t_prev is None else t_prev
    a_t = state.alphas_cumprod[t]
    a_prev = jnp.where(
        prev_t >= 0, state.alphas_cumprod[jnp.maximum(prev_t, 0)], state.final_alpha_cumprod
    )
    return a_t, a_prev


# The one table of the reverse update: every sampler path (the XLA loop, the fused Pallas tail,
# guidance) reads these six coefficients of a step and nothing else of the schedule:
#   x0 = clip((x_t - Q eps) / P),   x_prev = A x0 + B x_t + C eps + D z,   z ~ N(0, I)
# which is the paper's eq. (1), A^{k-1} = alpha (A^k - gamma eps_theta + N(0, sigma^2 I)),
# written through the clean-path estimate x0 as diffusers computes it.
COEFFICIENTS = ("P", "Q", "A", "B", "C", "D")
STEP_KINDS = ("ddpm", "ddim")


def step_coefficients(state: SchedulerState, t, kind: str = "ddim", eta: float = 0.0, t_prev=None):
    """[..., 6] float32 (P, Q, A, B, C, D) of the reverse step from training step(s) ``t`` to
    ``t_prev`` (default t - step_ratio; < 0: the end): ``kind`` "ddpm" (ancestral, variance
    "fixed_small") or "ddim" (``eta`` > 0 adds noise)."""
    if kind not in STEP_KINDS:
        raise ValueError(f"kind: expected one of {STEP_KINDS}, got {kind!r}")
    t = jnp.asarray(t)
    a_t, a_prev = alphas_at(state, t, t_prev)
    p, q = jnp.sqrt(a_t), jnp.sqrt(1.0 - a_t)
    zero = jnp.zeros_like(a_t)
    if kind == "ddpm":
        b_t, b_prev = 1.0 - a_t, 1.0 - a_prev
        cur_alpha = a_t / a_prev
        cur_beta = 1.0 - cur_alpha
        var = jnp.maximum(b_prev / b_t * cur_beta, 1e-20)  # "fixed_small"
        a = jnp.sqrt(a_prev) * cur_beta / b_t  # the posterior mean's x0 and x_t weights
        b = jnp.sqrt(cur_alpha) * b_prev / b_t
        rows = (p, q, a, b, zero, jnp.where(t > 0, jnp.sqrt(var), 0.0))
    else:
        var = (1.0 - a_prev) / (1.0 - a_t) * (1.0 - a_t / a_prev)
        std = eta * jnp.sqrt(var)
        rows = (p, q, jnp.sqrt(a_prev), zero, jnp.sqrt(1.0 - a_prev - std**2), std)
    return jnp.stack(rows, axis=-1).astype(jnp.float32)


def coefficient_table(state: SchedulerState, kind: str = "ddim", eta: float = 0.0):
    """[S, 6]: :func:`step_coefficients` at each of ``state.timesteps`` (the loop's rows)."""
    return step_coefficients(state, state.timesteps, kind, eta)


def x0_estimate(state: SchedulerState, coef, eps, x_t):
    """The clean-path estimate x0 = clip((x_t - Q eps) / P) of a step's coefficients ``coef``
    [6], clipped as the state says."""
    x0 = (x_t - coef[1] * eps) / coef[0]
    if state.clip_sample:
        x0 = jnp.clip(x0, -state.clip_sample_range, state.clip_sample_range)
    return x0


def apply_step(state: SchedulerState, coef, eps, x_t, noise=None):
    """x_prev = A x0 + B x_t + C eps + D z of a step's coefficients ``coef`` [6]; ``noise`` z is
    left out when None (steps that draw none: DDIM with eta 0)."""
    x0 = x0_estimate(state, coef, eps, x_t)
    y = coef[2] * x0 + coef[3] * x_t + coef[4] * eps
    return y if noise is None else y + coef[5] * noise


def pred_x0(state: SchedulerState, eps, t, x_t, a_t=None):
    """The clean-sample estimate x0 from eps at step t, clipped as the state says (``a_t`` is
    accepted for compatibility and unused: the table holds it)."""
    return x0_estimate(state, step_coefficients(state, t), eps, x_t)


def ddpm_step(state: SchedulerState, eps, t, x_t, noise):
    """One reverse DDPM step from training step ``t`` (scalar int) to ``t - step_ratio``.

    eps, x_t, noise: same shape, float32. ``noise`` is the standard-normal draw for the
    "fixed_small" variance term, unused at t = 0. Returns x_{t-1}.
    """
    return apply_step(state, step_coefficients(state, t, "ddpm"), eps, x_t, noise)


def ddim_step(state: SchedulerState, eps, t, x_t, eta: float = 0.0, noise=None):
    """One DDIM step from ``t`` to ``t - step_ratio``; ``noise`` is required when eta > 0."""
    if not isinstance(eta, int | float) or eta > 0:
        if noise is None:
            raise ValueError("noise: required by ddim_step when eta > 0")
    else:
        noise = None
    return apply_step(state, step_coefficients(state, t, "ddim", eta), eps, x_t, noise)


def add_noise(state: SchedulerState, x0, noise, t):
    """Forward process q(x_t | x_0): x0, noise [B, ...], t [B] int."""
    a = state.alphas_cumprod[t].reshape((-1,) + (1,) * (x0.ndim - 1))
    return jnp.sqrt(a) * x0 + jnp.sqrt(1.0 - a) * noise


def _alpha_sigma(alpha_cumprod):
    a = jnp.asarray(alpha_cumprod, jnp.float32)
    return jnp.sqrt(a), jnp.sqrt(1.0 - a)


def eps_from_output(prediction_type: str, alpha_cumprod, x_t, out):
    """A network's output at x_t as the noise estimate every step rule takes: ``out`` itself
    for "epsilon"; for "v_prediction" (v = alpha eps - sigma x0, Salimans & Ho 2022, arXiv
    2202.00512, Sec. 4) eps = sigma x_t + alpha v, with alpha = sqrt(alpha-bar_t), sigma =
    sqrt(1 - alpha-bar_t); the step's clean-path estimate (x_t - sigma eps) / alpha is then
    alpha x_t - sigma v, as diffusers computes it for v."""
    if prediction_type == "epsilon":
        return out
    if prediction_type != "v_prediction":
        raise ValueError(
            f"prediction_type: expected one of {PREDICTION_TYPES}, got {prediction_type!r}"
        )
    a, s = _alpha_sigma(alpha_cumprod)
    return s * x_t + a * out.astype(jnp.float32)


def v_target(alpha_cumprod, x0, eps):
    """The v a v-predicting network should give at x_t = alpha x0 + sigma eps."""
    a, s = _alpha_sigma(alpha_cumprod)
    return a * eps - s * x0


def x0_from_v(alpha_cumprod, x_t, v):
    """The clean path a v estimate gives at x_t: alpha x_t - sigma v (well conditioned at every
    timestep, where (x_t - sigma eps) / alpha divides by alpha ~ 5e-4 at the noisiest step of
    the paper's schedule)."""
    a, s = _alpha_sigma(alpha_cumprod)
    return a * x_t - s * v


def make_scheduler(kind: str, steps: int, num_train_timesteps: int = 100, **kw) -> SchedulerState:
    """``kind`` "ddpm" or "ddim" with ``steps`` inference steps."""
    if kind == "ddpm":
        return make_ddpm(num_train_timesteps, num_inference_steps=steps, **kw)
    if kind == "ddim":
        return make_ddim(num_train_timesteps, num_inference_steps=steps, **kw)
    raise ValueError(f"scheduler: expected 'ddpm' or 'ddim', got {kind!r}")
