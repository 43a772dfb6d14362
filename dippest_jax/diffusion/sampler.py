"""The whole reverse diffusion process as one jitted function.

One denoising loop (:func:`denoise_loop`, a ``lax.scan`` over the scheduler's steps) runs
whatever step function it is given; the step functions differ only in how the network's noise
estimate is computed (the denoiser: the Flax U-Net with XLA or GEMM convolutions, or the fused
Pallas kernels) and all of them apply the scheduler's update from one table of coefficients
(:func:`dippest_jax.diffusion.schedulers.coefficient_table`). ``sample`` is written for one
problem, vmapped over problems; the image is encoded once per problem.

Horizon T is a static bucket: a multiple of 8 and of the U-Net's downsampling factor; each
distinct T compiles once.

Endpoint inpainting (``inpaint=True``): after the initial draw and after every reverse step the
first point is overwritten with the start and the last with the goal (in the network frame), so
the returned path always begins and ends exactly at the endpoints. With ``inpaint=False`` the
network alone is responsible for reaching them (it is conditioned on both).

Randomness: ``keys`` holds one key per problem; problem b's samples use only ``keys[b]``, so a
batched call equals a loop of single-problem calls with the same keys, and problems in a batch
get independent noise.

How it is computed (convolution path, dtype, unroll, FiLM hoisting, kernel launch) is the
config's ``exec`` (:class:`dippest_jax.exec.ExecConfig`), resolved once per call.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp

from dippest_jax._checks import check_array, check_batch, check_range
from dippest_jax.diffusion.guidance import (
    GuidanceConfig,
    check_guidance_config,
    gradient_field,
    guide_eps,
)
from dippest_jax.diffusion.schedulers import (
    NoiseSchedule,
    SchedulerState,
    apply_step,
    coefficient_table,
    make_scheduler,
    x0_estimate,
)
from dippest_jax.exec import AUTO_PALLAS_MAX_WIDTH, ExecConfig
from dippest_jax.model import (
    ModelConfig,
    encode_problem,
    film_table,
    fused,
    local_features,
    net_to_pixels,
    pixels_to_net,
    predict_noise_from_cond,
    predict_noise_from_film,
)

HORIZON_MULTIPLE = 8


@dataclass(frozen=True)
class SamplerConfig:
    scheduler: str = "ddim"  # "ddim" or "ddpm"
    steps: int = 10  # inference steps (<= schedule.num_train_timesteps)
    horizon: int = 64  # T, a multiple of 8
    num_samples: int = 1
    inpaint: bool = False
    eta: float = 0.0  # DDIM only
    # the noise schedule the network was trained with (a checkpoint's record; the paper's)
    schedule: NoiseSchedule = field(default_factory=NoiseSchedule)
    # obstacle-cost guidance (dippest_jax.diffusion.guidance; scale 0 = off): needs cost maps in
    # the call
    guidance: GuidanceConfig = GuidanceConfig()
    # how it is computed, the same result up to float rounding (dippest_jax.exec)
    exec: ExecConfig = field(default_factory=ExecConfig)

    def replace(self, **changes) -> SamplerConfig:
        return dataclasses.replace(self, **changes)


def make_sampler_scheduler(scfg: SamplerConfig) -> SchedulerState:
    sch = scfg.schedule
    return make_scheduler(
        scfg.scheduler,
        scfg.steps,
        sch.num_train_timesteps,
        beta_schedule=sch.beta_schedule,
        clip_sample=sch.clip_sample,
    )


def check_sampler_config(model_cfg: ModelConfig, scfg: SamplerConfig) -> None:
    if scfg.scheduler not in ("ddim", "ddpm"):
        raise ValueError(f"scheduler: expected 'ddim' or 'ddpm', got {scfg.scheduler!r}")
    if not isinstance(scfg.schedule, NoiseSchedule):
        raise TypeError(f"schedule: expected a NoiseSchedule, got {scfg.schedule!r}")
    n_train = scfg.schedule.num_train_timesteps
    if not isinstance(scfg.steps, int) or not 1 <= scfg.steps <= n_train:
        raise ValueError(f"steps: expected an int in [1, {n_train}], got {scfg.steps!r}")
    mult = max(HORIZON_MULTIPLE, model_cfg.unet.downsample_factor)
    if not isinstance(scfg.horizon, int) or scfg.horizon <= 0 or scfg.horizon % mult:
        raise ValueError(f"horizon: expected a positive multiple of {mult}, got {scfg.horizon!r}")
    if not isinstance(scfg.num_samples, int) or scfg.num_samples < 1:
        raise ValueError(f"num_samples: expected an int >= 1, got {scfg.num_samples!r}")
    if scfg.eta < 0:
        raise ValueError(f"eta: expected >= 0, got {scfg.eta}")
    if not isinstance(scfg.exec, ExecConfig):
        raise TypeError(f"exec: expected an ExecConfig, got {scfg.exec!r}")
    if scfg.exec.conv == "pallas":
        if model_cfg.unet.local_dim:
            raise ValueError(
                "exec.conv: 'pallas' (the fused step) does not read local map features; "
                "this model has them (cfg.local): use 'auto', 'matmul' or 'xla'"
            )
        fused.check_config(model_cfg.unet, scfg.horizon)
    check_guidance_config(scfg.guidance)


def pallas_ok(model_cfg: ModelConfig, horizons, hoist_film: bool = True) -> bool:
    """Whether "auto" may pick the fused Pallas step for sampling at each of ``horizons`` (an int
    or several): hoisted FiLM, a network and horizons ``fused.check_config`` accepts, and levels
    no wider than ``AUTO_PALLAS_MAX_WIDTH`` (the widths it was measured at)."""
    hs = (horizons,) if isinstance(horizons, int) else tuple(horizons)
    unet = model_cfg.unet
    narrow = max(unet.down_dims) <= AUTO_PALLAS_MAX_WIDTH
    plain = not unet.local_dim  # the fused step reads no local map features
    return hoist_film and narrow and plain and all(fused.supports(unet, h) for h in hs)


def resolve_exec(model_cfg: ModelConfig, scfg: SamplerConfig, n_problems: int) -> ExecConfig:
    """``scfg.exec`` with "auto" resolved for ``n_problems`` problems sampled in one call."""
    rows = n_problems * scfg.num_samples * scfg.horizon
    ok = pallas_ok(model_cfg, scfg.horizon, scfg.exec.hoist_film)
    return scfg.exec.resolve(rows=rows, n_envs=n_problems, pallas_ok=ok)


def with_exec_dtype(model_cfg: ModelConfig, ex: ExecConfig) -> ModelConfig:
    """The model config that computes in ``ex.dtype`` (unchanged when None)."""
    return model_cfg if ex.dtype is None else model_cfg.replace(compute_dtype=ex.dtype)


def denoise_loop(step_fn, x, n_steps: int, unroll: int = 1):
    """The one denoising loop: ``x <- step_fn(x, i)`` for step index i = 0 .. n_steps - 1 (the
    scheduler's timesteps in order), as one ``lax.scan``. ``x`` is any pytree."""
    body = lambda x, i: (step_fn(x, i), None)
    idx = jnp.arange(n_steps, dtype=jnp.int32)
    return jax.lax.scan(body, x, idx, unroll=unroll)[0]


def _step_film(model_cfg, scfg, sched, params, cond):
    """cond [D] -> {block: [S, n]}, the FiLM vectors of every denoising step (or None)."""
    if not scfg.exec.hoist_film:
        return None
    ts = sched.timesteps
    return film_table(model_cfg, params, ts, jnp.broadcast_to(cond, (ts.shape[0], cond.shape[0])))


def _loop_params(model_cfg: ModelConfig, params: dict) -> dict:
    """The weights the hoisted loop reads: with a compute dtype other than float32, the U-Net's
    kernels cast to it once, before the loop (its convolutions cast them anyway, so the result
    is the same, but each step then reads half the bytes). Norm scales and biases are left."""
    dt = jnp.dtype(model_cfg.compute_dtype)
    if dt == jnp.float32:
        return params
    cast = lambda a: a.astype(dt) if a.ndim >= 2 and a.dtype == jnp.float32 else a
    return {**params, "unet": jax.tree.map(cast, params["unet"])}


def _update(model_cfg, scfg, sched, coef, start, goal, field, x, eps, i, noise):
    """One reverse step of one sample after the network: guidance (when on), the scheduler's
    update with row ``i`` of the coefficient table ``coef`` and inpainting. x, eps, noise [T, 2]
    (noise: this step's; None when the scheduler draws none)."""
    row = coef[i]
    if scfg.guidance.on:
        size = field.shape[:2]
        to_px = lambda n: net_to_pixels(model_cfg, n, size)
        to_net = lambda p: pixels_to_net(model_cfg, p, size)
        a_t = sched.alphas_cumprod[sched.timesteps[i]]
        x0 = x0_estimate(sched, row, eps, x)
        eps = guide_eps(scfg.guidance, field, x0, x, a_t, to_px, to_net)
    return _pin(scfg, start, goal, apply_step(sched, row, eps, x, noise))


def _pin(scfg, start, goal, x):
    return x.at[0].set(start).at[-1].set(goal) if scfg.inpaint else x


def _draws_noise(scfg) -> bool:
    return scfg.scheduler == "ddpm" or scfg.eta > 0


def _init_noise(scfg, start, goal, key, n_steps: int, predraw: bool = False):
    """One sample's initial path and what its reverse steps draw their noise from, from its
    key: None when they draw none (DDIM with eta 0), else the steps' keys [n_steps], or with
    ``predraw`` their noise [n_steps, T, 2] drawn here, before the loop, in one call (the same
    values; fewer kernels a step: the fused loop uses it)."""
    k_init, k_steps = jax.random.split(key)
    x = _pin(scfg, start, goal, jax.random.normal(k_init, (scfg.horizon, 2), jnp.float32))
    if not _draws_noise(scfg):
        return x, None
    keys = jax.random.split(k_steps, n_steps)
    return x, jax.vmap(partial(_draw, scfg))(keys) if predraw else keys


def _draw(scfg, key):
    """A step's standard-normal noise for one sample [T, 2]."""
    return jax.random.normal(key, (scfg.horizon, 2), jnp.float32)


def _xla_step(model_cfg, scfg, sched, coef, params, cond, film, start, goal, field, local_map,
              step_keys):  # fmt: skip
    """The step function of one sample with the Flax U-Net as denoiser (XLA or GEMM
    convolutions): step(x [T, 2], i) -> x."""
    impl = scfg.exec.conv

    def denoiser(x, i):
        loc = None if local_map is None else local_features(model_cfg, local_map[None], x[None])
        if film is None:
            t = sched.timesteps[i]
            return predict_noise_from_cond(model_cfg, params, x[None], t[None], cond[None], loc)[0]
        f = {name: v[i][None] for name, v in film.items()}
        return predict_noise_from_film(model_cfg, params, x[None], f, impl, loc)[0]

    def step(x, i):
        z = None if step_keys is None else _draw(scfg, step_keys[i])
        return _update(model_cfg, scfg, sched, coef, start, goal, field, x, denoiser(x, i), i, z)

    return step


def _fused_step(model_cfg, scfg, sched, coef, fparams, film, start, goal, field, noise):
    """The step function of all of a problem's samples with the fused Pallas U-Net as denoiser:
    step(x [S, T, 2], i) -> x; noise [steps, S, T, 2] or None."""
    dt = jnp.dtype(model_cfg.compute_dtype)
    kc = scfg.exec.kernels
    upd = jax.vmap(
        partial(_update, model_cfg, scfg, sched, coef, start, goal, field), (0, 0, None, 0)
    )

    def step(x, i):
        eps = fused.unet_eps(model_cfg.unet, fparams, x, film, i[None], dtype=dt, kernels=kc)
        return upd(x, eps, i, None if noise is None else noise[i])

    return step


def _fused_tail_step(model_cfg, scfg, sched, coef, fparams, film, start, goal, n_samples, noise):
    """The step function with the whole step -- U-Net, update and inpainting -- in fused
    kernels (``exec.kernels.fused_tail``), on the samples' layout buffer [S, R, IN_PAD]."""
    t = scfg.horizon
    dt = jnp.dtype(model_cfg.compute_dtype)
    pad = lambda a: jnp.pad(a, [(0, 0)] * (a.ndim - 1) + [(0, fused.IN_PAD - a.shape[-1])])
    pins = jnp.broadcast_to(pad(jnp.stack([start, goal]))[None], (n_samples, 2, fused.IN_PAD))
    z = None
    if noise is not None:  # [steps, S, rows, IN_PAD], rows past T zero
        z = pad(noise)
        z = jnp.pad(z, ((0, 0), (0, 0), (0, fused.rows_of(t) - t), (0, 0)))
    clip = sched.clip_sample_range if sched.clip_sample else None
    kw = dict(z=z, clip=clip, inpaint=scfg.inpaint, dtype=dt, kernels=scfg.exec.kernels)

    def step(xb, i):
        return fused.denoise_step(model_cfg.unet, fparams, xb, t, film, i[None], coef, pins, **kw)

    return step


def _denoise_problem(model_cfg, scfg, sched, coef, params, loop_params, fparams, cond, start,
                     goal, field, key, local_map):  # fmt: skip
    """All of one problem's samples -> [S, T, 2] (network frame)."""
    n = sched.timesteps.shape[0]
    unroll = scfg.exec.unroll
    keys = jax.random.split(key, scfg.num_samples)
    film = _step_film(model_cfg, scfg, sched, params, cond)
    if scfg.exec.conv != "pallas":

        def one(key):
            x, step_keys = _init_noise(scfg, start, goal, key, n)
            step = _xla_step(model_cfg, scfg, sched, coef, loop_params, cond, film, start, goal,
                             field, local_map, step_keys)  # fmt: skip
            return denoise_loop(step, x, n, unroll)

        return jax.vmap(one)(keys)
    init = partial(_init_noise, scfg, start, goal, n_steps=n, predraw=True)
    x, noise = jax.vmap(init)(keys)
    noise = None if noise is None else jnp.swapaxes(noise, 0, 1)  # [steps, samples, T, 2]
    if scfg.exec.kernels.fused_tail and not scfg.guidance.on:
        step = _fused_tail_step(model_cfg, scfg, sched, coef, fparams, film, start, goal,
                                x.shape[0], noise)  # fmt: skip
        xb = denoise_loop(step, fused.to_layout(x, fused.IN_PAD), n, unroll)
        return fused.from_layout(xb, scfg.horizon)[..., : x.shape[-1]]
    step = _fused_step(model_cfg, scfg, sched, coef, fparams, film, start, goal, field, noise)
    return denoise_loop(step, x, n, unroll)


def sample(
    model_cfg: ModelConfig, scfg: SamplerConfig, params, images, starts, goals, keys, costs=None
):
    """Run the reverse process for a batch of problems.

    images [B, H, W, 3] float32 in [0, 1] (H, W = layout.image_size); starts, goals [B, 2] in the
    network frame; keys [B] (``jax.random.split(key, B)``); costs [B, H', W'] guidance cost maps
    (:func:`dippest_jax.diffusion.guidance.obstacle_cost`, any size; required when
    ``scfg.guidance`` is on) -> paths [B, num_samples, T, 2] in the network frame.
    """
    check_sampler_config(model_cfg, scfg)
    check_array("keys", keys, 1)
    check_batch(("images", "starts", "goals", "keys"), images, starts, goals, keys)
    ex = scfg.exec if scfg.exec.resolved else resolve_exec(model_cfg, scfg, images.shape[0])
    enc_cfg = with_exec_dtype(model_cfg, ex)
    cond, local_maps = encode_problem(enc_cfg, params, images, starts, goals, ex.encoder_conv)
    return sample_from_cond(
        model_cfg, scfg.replace(exec=ex), params, cond, starts, goals, keys, costs, local_maps
    )


def sample_from_cond(
    model_cfg: ModelConfig,
    scfg: SamplerConfig,
    params,
    cond,
    starts,
    goals,
    keys,
    costs=None,
    local_maps=None,
):
    """:func:`sample` with the conditioning given: cond [B, global_cond_dim] and, for models
    with local map features, local_maps [B, h, w, C] (both from ``model.encode_problem``),
    starts/goals [B, 2] network frame (used for inpainting), keys [B], costs as in
    :func:`sample` -> paths [B, num_samples, T, 2]. For callers that encode an image once and
    plan several times."""
    check_sampler_config(model_cfg, scfg)
    check_batch(("cond", "starts", "goals", "keys"), cond, starts, goals, keys)
    if model_cfg.unet.local_dim and local_maps is None:
        raise ValueError(
            "local_maps: this model reads local map features (cfg.local); pass the maps "
            "from model.encode_problem"
        )
    if not model_cfg.unet.local_dim and local_maps is not None:
        raise ValueError("local_maps: this model has no local map features (cfg.local is None)")
    if local_maps is not None:
        check_array(
            "local_maps", local_maps, 4, (cond.shape[0], None, None, model_cfg.unet.local_dim)
        )
    if scfg.guidance.on:
        if costs is None:
            raise ValueError(
                "costs: guidance is on (scfg.guidance.scale > 0) but no cost maps given"
            )
        check_array("costs", costs, 3, (cond.shape[0], None, None), kind="float")
    ex = scfg.exec if scfg.exec.resolved else resolve_exec(model_cfg, scfg, cond.shape[0])
    scfg = scfg.replace(exec=ex)
    model_cfg = with_exec_dtype(model_cfg, ex)
    sched = make_sampler_scheduler(scfg)
    coef = coefficient_table(sched, scfg.scheduler, scfg.eta)
    loop_params = _loop_params(model_cfg, params) if ex.hoist_film else params
    fparams = fused.prepare_params(loop_params["unet"]) if ex.conv == "pallas" else None
    fields = jax.vmap(gradient_field)(costs) if scfg.guidance.on else None  # once per call
    one = partial(_denoise_problem, model_cfg, scfg, sched, coef, params, loop_params, fparams)
    return jax.vmap(one)(cond, starts, goals, fields, keys, local_maps)


def make_sample_fn(model_cfg: ModelConfig, scfg: SamplerConfig):
    """A jitted ``fn(params, images, starts, goals, keys)`` with its inputs checked outside jit."""
    check_sampler_config(model_cfg, scfg)
    jitted = jax.jit(partial(sample, model_cfg, scfg))
    h, w = model_cfg.layout.image_size

    def fn(params, images, starts, goals, keys):
        check_array("images", images, 4, (None, h, w, 3), kind="float")
        check_range("images", images, 0.0, 1.0)
        check_array("starts", starts, 2, (None, 2), kind="float")
        check_array("goals", goals, 2, (None, 2), kind="float")
        return jitted(params, images, starts, goals, keys)

    fn.jitted = jitted
    return fn
