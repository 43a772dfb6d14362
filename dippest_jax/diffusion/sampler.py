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
    route_cost,
    route_fields,
    route_noise,
    sample_scales,
)
from dippest_jax.diffusion.schedulers import (
    NoiseSchedule,
    SchedulerState,
    eps_from_output,
    step_coefficients,
    x0_estimate,
)
from dippest_jax.diffusion.solvers import Solver, get_solver, solver_state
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
    trace_route,
    wavefront,
    with_fields,
)

HORIZON_MULTIPLE = 8


@dataclass(frozen=True)
class SamplerConfig:
    # the step rule: "ddim", "ddpm", "dpm++2m" or a dippest_jax.diffusion.solvers.Solver
    scheduler: str | Solver = "ddim"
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
    # warm start (SDEdit-style partial reverse process): with init_paths given to the sampler,
    # noise them to the timestep this many steps before the end and run only those steps;
    # None or >= steps: the cold start from pure noise (init_paths ignored)
    warm_steps: int | None = None

    @property
    def first_step(self) -> int:
        """The index of the first reverse step run (0 unless warm-started)."""
        if self.warm_steps is None or self.warm_steps >= self.steps:
            return 0
        return self.steps - self.warm_steps

    def replace(self, **changes) -> SamplerConfig:
        return dataclasses.replace(self, **changes)


def sampler_solver(scfg: SamplerConfig) -> Solver:
    return get_solver(scfg.scheduler, scfg.eta)


def make_sampler_scheduler(scfg: SamplerConfig) -> SchedulerState:
    """The schedule tables and the solver's timesteps of ``scfg``."""
    sch = scfg.schedule
    return solver_state(
        sampler_solver(scfg),
        scfg.steps,
        sch.num_train_timesteps,
        sch.beta_schedule,
        sch.clip_sample,
    )


def check_sampler_config(model_cfg: ModelConfig, scfg: SamplerConfig) -> None:
    solver = sampler_solver(scfg)  # names an unknown scheduler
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
    w = scfg.warm_steps
    if w is not None and (isinstance(w, bool) or not isinstance(w, int) or w < 1):
        raise ValueError(f"warm_steps: expected None or an int >= 1, got {w!r}")
    if scfg.eta > 0 and scfg.scheduler not in ("ddim",):
        raise ValueError(f"eta: only DDIM takes eta > 0, got {scfg.eta} with {solver.name!r}")
    if scfg.exec.conv == "pallas":
        fused.check_config(model_cfg.unet, scfg.horizon)
    check_guidance_config(scfg.guidance)


def pallas_ok(model_cfg: ModelConfig, horizons, hoist_film: bool = True) -> bool:
    """Whether "auto" may pick the fused Pallas step for sampling at each of ``horizons`` (an int
    or several): hoisted FiLM, a network and horizons ``fused.check_config`` accepts, and levels
    no wider than ``AUTO_PALLAS_MAX_WIDTH`` (the widths it was measured at)."""
    hs = (horizons,) if isinstance(horizons, int) else tuple(horizons)
    unet = model_cfg.unet
    narrow = max(unet.down_dims) <= AUTO_PALLAS_MAX_WIDTH
    return hoist_film and narrow and all(fused.supports(unet, h) for h in hs)


def resolve_exec(model_cfg: ModelConfig, scfg: SamplerConfig, n_problems: int) -> ExecConfig:
    """``scfg.exec`` with "auto" resolved for ``n_problems`` problems sampled in one call."""
    rows = n_problems * scfg.num_samples * scfg.horizon
    ok = pallas_ok(model_cfg, scfg.horizon, scfg.exec.hoist_film)
    return scfg.exec.resolve(rows=rows, n_envs=n_problems, pallas_ok=ok)


def with_exec_dtype(model_cfg: ModelConfig, ex: ExecConfig) -> ModelConfig:
    """The model config that computes in ``ex.dtype`` (unchanged when None)."""
    return model_cfg if ex.dtype is None else model_cfg.replace(compute_dtype=ex.dtype)


def denoise_loop(step_fn, x, n_steps: int, unroll: int = 1, first: int = 0):
    """The one denoising loop: ``x <- step_fn(x, i)`` for step index i = first .. n_steps - 1
    (the solver's timesteps in order), as one ``lax.scan``. ``x`` is any pytree."""
    body = lambda x, i: (step_fn(x, i), None)
    idx = jnp.arange(first, n_steps, dtype=jnp.int32)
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


def _update(model_cfg, scfg, solver, sched, coef, start, goal, field, xc, eps, i, noise,
            scale=None):  # fmt: skip
    """One reverse step of one sample after the network: guidance (when on), the solver's step
    (for linear rules row ``i`` of the coefficient table ``coef``) and inpainting. xc: x [T, 2],
    or (x, the solver's carry) for rules with a carry; eps, noise [T, 2] (eps: the network's
    output, its noise estimate or, for a "v_prediction" schedule, v; noise: this step's; None
    when the solver draws none); scale: this sample's guidance scale under
    ``guidance.spread`` (0: unguided), None without a spread."""
    x, carry = xc if solver.init is not None else (xc, None)
    pred = scfg.schedule.prediction_type
    if pred != "epsilon":
        eps = eps_from_output(pred, sched.alphas_cumprod[sched.timesteps[i]], x, eps)
    if scfg.guidance.on:
        size = field.shape[:2]
        to_px = lambda n: net_to_pixels(model_cfg, n, size)
        to_net = lambda p: pixels_to_net(model_cfg, p, size)
        t = sched.timesteps[i]
        a_t = sched.alphas_cumprod[t]
        x0 = x0_estimate(sched, step_coefficients(sched, t), eps, x)
        guided = guide_eps(
            scfg.guidance, field, x0, x, a_t, to_px, to_net, scale, scfg.exec.band_unroll,
            scfg.exec.band_impl,
        )  # fmt: skip
        eps = guided if scale is None else jnp.where(scale > 0, guided, eps)
    x, carry = solver.apply(sched, carry, i, x, eps, noise, coef)
    x = _pin(scfg, start, goal, x)
    return (x, carry) if solver.init is not None else x


def _pin(scfg, start, goal, x):
    return x.at[0].set(start).at[-1].set(goal) if scfg.inpaint else x


def _draws_noise(scfg) -> bool:
    return sampler_solver(scfg).draws_noise


def _init_noise(scfg, start, goal, key, n_steps: int, predraw: bool = False, sched=None,
                init_path=None):  # fmt: skip
    """One sample's initial path and what its reverse steps draw their noise from, from its
    key: None when they draw none (DDIM with eta 0), else the steps' keys [n_steps], or with
    ``predraw`` their noise [n_steps, T, 2] drawn here, before the loop, in one call (the same
    values; fewer kernels a step: the fused loop uses it). Warm-started (``scfg.first_step`` >
    0 and ``init_path`` [T, 2] given): the initial path is ``init_path`` noised to the first
    step's timestep with the same draw (q(x_t | x_0), ``sched``'s tables)."""
    k_init, k_steps = jax.random.split(key)
    z = jax.random.normal(k_init, (scfg.horizon, 2), jnp.float32)
    if scfg.first_step and init_path is not None:
        a = sched.alphas_cumprod[sched.timesteps[scfg.first_step]]
        z = jnp.sqrt(a) * init_path + jnp.sqrt(1.0 - a) * z
    x = _pin(scfg, start, goal, z)
    if not _draws_noise(scfg):
        return x, None
    keys = jax.random.split(k_steps, n_steps)
    return x, jax.vmap(partial(_draw, scfg))(keys) if predraw else keys


def _draw(scfg, key):
    """A step's standard-normal noise for one sample [T, 2]."""
    return jax.random.normal(key, (scfg.horizon, 2), jnp.float32)


def _xla_step(model_cfg, scfg, sched, coef, params, cond, film, start, goal, field, local_map,
              step_keys, scale=None):  # fmt: skip
    """The step function of one sample with the Flax U-Net as denoiser (XLA or GEMM
    convolutions): step(x [T, 2], i) -> x (x with the solver's carry for rules that have one)."""
    impl = scfg.exec.conv

    def denoiser(x, i):
        loc = None if local_map is None else local_features(model_cfg, local_map[None], x[None])
        if film is None:
            t = sched.timesteps[i]
            return predict_noise_from_cond(model_cfg, params, x[None], t[None], cond[None], loc)[0]
        f = {name: v[i][None] for name, v in film.items()}
        return predict_noise_from_film(model_cfg, params, x[None], f, impl, loc)[0]

    solver = sampler_solver(scfg)

    def step(xc, i):
        x = xc[0] if solver.init is not None else xc
        z = None if step_keys is None else _draw(scfg, step_keys[i])
        eps = denoiser(x, i)
        return _update(
            model_cfg, scfg, solver, sched, coef, start, goal, field, xc, eps, i, z, scale
        )

    return step


def _samples_local(model_cfg, local_map, x, per_sample: bool = False):
    """local_map [h, w, C] of one problem (or None; with ``per_sample`` [S, h, w, C], one per
    sample), x [S, T, 2] its samples -> [S, T, C]."""
    if local_map is None:
        return None
    read = lambda m, xi: local_features(model_cfg, m[None], xi[None])[0]
    return jax.vmap(read, (0 if per_sample else None, 0))(local_map, x)


def _fused_step(model_cfg, scfg, sched, coef, fparams, film, start, goal, field, noise,
                local_map, scales=None):  # fmt: skip
    """The step function of all of a problem's samples with the fused Pallas U-Net as denoiser:
    step(x [S, T, 2], i) -> x (with the solver's carry); noise [steps, S, T, 2] or None;
    local_map [h, w, C] (the problem's local map features) or None."""
    dt = jnp.dtype(model_cfg.compute_dtype)
    kc = scfg.exec.kernels
    solver = sampler_solver(scfg)
    per = scfg.guidance.per_sample_routes
    upd = jax.vmap(
        partial(_update, model_cfg, scfg, solver, sched, coef, start, goal),
        (0 if per else None, 0, 0, None, 0, None if scales is None else 0),
    )

    def step(xc, i):
        x = xc[0] if solver.init is not None else xc
        loc = _samples_local(model_cfg, local_map, x, per)
        eps = fused.unet_eps(
            model_cfg.unet, fparams, x, film, i[None], local=loc, dtype=dt, kernels=kc
        )
        return upd(field, xc, eps, i, None if noise is None else noise[i], scales)

    return step


def _fused_tail_step(model_cfg, scfg, sched, coef, fparams, film, start, goal, n_samples, noise,
                     local_map):  # fmt: skip
    """The step function with the whole step -- U-Net, update and inpainting -- in fused
    kernels (``exec.kernels.fused_tail``), on the samples' layout buffer [S, R, IN_PAD]; the
    local map features (local_map [h, w, C] or None) are gathered at each step's waypoints."""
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
        x = fused.from_layout(xb, t)[..., : model_cfg.unet.input_dim].astype(jnp.float32)
        loc = _samples_local(model_cfg, local_map, x)
        return fused.denoise_step(
            model_cfg.unet, fparams, xb, t, film, i[None], coef, pins, local=loc, **kw
        )

    return step


def _denoise_problem(model_cfg, scfg, sched, coef, params, loop_params, fparams, cond, start,
                     goal, field, key, local_map, init_paths):  # fmt: skip
    """All of one problem's samples -> [S, T, 2] (network frame); init_paths [S, T, 2] or None
    (the warm start's paths). With ``guidance.per_sample_routes`` field and local_map have a
    leading samples axis [S, ...]: each sample's own."""
    n = sched.timesteps.shape[0]
    first = scfg.first_step if init_paths is not None else 0
    unroll = scfg.exec.unroll
    keys = jax.random.split(key, scfg.num_samples)
    film = _step_film(model_cfg, scfg, sched, params, cond)
    solver = sampler_solver(scfg)
    with_carry = lambda x: (x, solver.init_carry(x)) if solver.init is not None else x
    path_of = lambda xc: xc[0] if solver.init is not None else xc
    scales = sample_scales(scfg.guidance, scfg.num_samples) if scfg.guidance.on else None
    if scfg.exec.conv != "pallas":

        def one(key, init_path, scale, field, local_map):
            x, step_keys = _init_noise(scfg, start, goal, key, n, sched=sched, init_path=init_path)
            step = _xla_step(model_cfg, scfg, sched, coef, loop_params, cond, film, start, goal,
                             field, local_map, step_keys, scale)  # fmt: skip
            return path_of(denoise_loop(step, with_carry(x), n, unroll, first))

        per = 0 if scfg.guidance.per_sample_routes else None
        axes = (0, 0, None if scales is None else 0, per, per)
        return jax.vmap(one, axes)(keys, init_paths, scales, field, local_map)
    init = partial(_init_noise, scfg, start, goal, n_steps=n, predraw=True, sched=sched)
    x, noise = jax.vmap(lambda k, p: init(k, init_path=p))(keys, init_paths)
    noise = None if noise is None else jnp.swapaxes(noise, 0, 1)  # [steps, samples, T, 2]
    # the fused tail applies the step to the noise estimate inside its kernel
    eps_out = scfg.schedule.prediction_type == "epsilon"
    if scfg.exec.kernels.fused_tail and not scfg.guidance.on and solver.linear and eps_out:
        step = _fused_tail_step(model_cfg, scfg, sched, coef, fparams, film, start, goal,
                                x.shape[0], noise, local_map)  # fmt: skip
        xb = denoise_loop(step, fused.to_layout(x, fused.IN_PAD), n, unroll, first)
        return fused.from_layout(xb, scfg.horizon)[..., : x.shape[-1]]
    step = _fused_step(model_cfg, scfg, sched, coef, fparams, film, start, goal, field, noise,
                       local_map, scales)  # fmt: skip
    return path_of(denoise_loop(step, jax.vmap(with_carry)(x), n, unroll, first))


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
    per = scfg.guidance.per_sample_routes
    # with per-sample routes the encoder's own fields (a model whose head returns them) are the
    # first sample's: the sampler reuses them instead of propagating the same costs again
    reuse = per and model_cfg.local is not None and model_cfg.local.fields
    cond, local_maps, *extra = encode_problem(
        enc_cfg, params, images, starts, goals, ex.encoder_conv, with_fields=reuse,
        with_costs=per, wave_check=ex.wave_check, wave_impl=ex.wave_impl,
    )  # fmt: skip
    return sample_from_cond(
        model_cfg, scfg.replace(exec=ex), params, cond, starts, goals, keys, costs, local_maps,
        route_costs=extra[-1] if per else None, wave_fields=extra[0] if reuse else None,
    )  # fmt: skip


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
    init_paths=None,
    route_costs=None,
    wave_fields=None,
):
    """:func:`sample` with the conditioning given: cond [B, global_cond_dim] and, for models
    with local map features, local_maps [B, h, w, C] (both from ``model.encode_problem``),
    starts/goals [B, 2] network frame (used for inpainting), keys [B], costs as in
    :func:`sample` -> paths [B, num_samples, T, 2]. For callers that encode an image once and
    plan several times. init_paths [B, num_samples, T, 2] (network frame): the warm start's
    paths (``scfg.warm_steps``), e.g. the previous plan. route_costs: the wavefront's input
    (``encode_problem(..., with_costs=True)``), which ``guidance.route_noise`` perturbs per
    sample (needed then, ignored otherwise). wave_fields [B, h, w, 2]: optional, the wavefront's
    fields of the unperturbed route_costs (``encode_problem(..., with_fields=True)`` of a model
    with ``local.fields``), which the first sample (whose costs are not perturbed) and, without
    ``guidance.route_noise``, every sample reuses instead of propagating them again: the same
    fields, one wavefront fewer a problem."""
    check_sampler_config(model_cfg, scfg)
    if init_paths is not None:
        check_array(
            "init_paths", init_paths, 4, (cond.shape[0], scfg.num_samples, scfg.horizon, 2),
            kind="float",
        )  # fmt: skip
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
        for name in ("route", "progress"):
            if getattr(scfg.guidance, name) > 0 and not (
                model_cfg.local is not None and model_cfg.local.propagate
            ):
                raise ValueError(
                    f"guidance.{name}: the route terms need a model with propagated fields "
                    "(model.local.propagate > 0); set it to 0 for this model"
                )
        if scfg.guidance.per_sample_routes:
            if not (model_cfg.local is not None and model_cfg.local.propagate):
                name = "route_noise" if scfg.guidance.route_noise > 0 else "route_start"
                raise ValueError(
                    f"guidance.{name}: per-sample routes need a model with propagated "
                    "fields (model.local.propagate > 0); set it to 0 for this model"
                )
            if route_costs is None:
                raise ValueError(
                    "route_costs: guidance.route_noise > 0 or route_start > 0 reads the "
                    "network's step costs; pass encode_problem(..., with_costs=True)'s last output"
                )
            check_array("route_costs[0]", route_costs[0], 4, local_maps.shape[:3] + (8,))
            check_array("route_costs[1]", route_costs[1], 3, (cond.shape[0], 2, 2))
            if wave_fields is not None:
                check_array("wave_fields", wave_fields, 4, local_maps.shape[:3] + (2,))
    g = scfg.guidance
    per = g.per_sample_routes
    ex = scfg.exec if scfg.exec.resolved else resolve_exec(model_cfg, scfg, cond.shape[0])
    scfg = scfg.replace(exec=ex)
    # per problem, or per sample ([S, ...] inside the batch's map) with per-sample routes
    each = (lambda f: jax.vmap(jax.vmap(f))) if per else jax.vmap
    if per:  # each sample's own local map [B, S, h, w, C] from perturbed costs
        sweeps = model_cfg.local.propagate
        reroute = partial(_rerouted_maps, g, scfg.num_samples, sweeps, ex.wave_check, ex.wave_impl)
        local_maps, d, cost = jax.vmap(reroute)(
            keys, local_maps.astype(jnp.float32), *route_costs, wave_fields
        )
        warm = g.route_warm_steps(scfg.steps)
        if warm is not None and init_paths is None:  # each sample from its own route
            init_paths = jax.vmap(
                jax.vmap(partial(_route_path, model_cfg, scfg.horizon), (0, 0, None, None, None)),
            )(d[..., 1], cost, route_costs[1], starts, goals)
            scfg = scfg.replace(warm_steps=warm)
    if g.on:
        hw = costs.shape[1:]
        if per:
            costs = jnp.broadcast_to(costs[:, None], (cond.shape[0], scfg.num_samples) + hw)
        if g.route > 0:
            valley = each(lambda m: route_cost(m, hw))(local_maps.astype(jnp.float32))
            costs = costs + g.route * valley
    model_cfg = with_exec_dtype(model_cfg, ex)
    sched = make_sampler_scheduler(scfg)
    solver = sampler_solver(scfg)
    coef = solver.table(sched) if solver.linear else None  # [S, 6]: linear rules
    loop_params = _loop_params(model_cfg, params) if ex.hoist_film else params
    fparams = fused.prepare_params(loop_params["unet"]) if ex.conv == "pallas" else None
    fields = each(gradient_field)(costs) if g.on else None  # once per call
    if g.on and g.progress > 0:
        ab = each(lambda m: route_fields(m, hw, g.progress_cap))(local_maps.astype(jnp.float32))
        fields = jnp.concatenate([fields, ab], axis=-1)
    one = partial(_denoise_problem, model_cfg, scfg, sched, coef, params, loop_params, fparams)
    return jax.vmap(one)(cond, starts, goals, fields, keys, local_maps, init_paths)


# the stream of a problem's key that draws its route perturbations (guidance.route_noise)
ROUTE_NOISE_STREAM = 0x726F75


def _rerouted_maps(
    g: GuidanceConfig,
    num_samples: int,
    sweeps: int,
    check: int,
    impl: str,
    key,
    local_map,
    cost,
    seeds,
    d0=None,
):
    """One problem's local map [h, w, C], step costs [h, w, 8] and seeds [2, 2] -> each
    sample's local map [S, h, w, C], its fields from the costs times exp(``route_noise``)
    (:func:`dippest_jax.diffusion.guidance.route_noise`; the first sample's unperturbed), the
    fields [S, h, w, 2] (unclipped) and the costs [S, h, w, 8] they were propagated from.
    d0 [h, w, 2]: the unperturbed costs' fields, if known (the encoder's): the first sample's,
    and every sample's without ``route_noise``, are then d0 and only the others propagate."""
    h, w = cost.shape[:2]
    maps = jnp.broadcast_to(local_map[None], (num_samples,) + local_map.shape)
    c0 = cost.astype(jnp.float32)
    if g.route_noise > 0:
        n = route_noise(g, jax.random.fold_in(key, ROUTE_NOISE_STREAM), num_samples, h, w)
        c = c0[None] * jnp.exp(n)[..., None]
    else:
        c = jnp.broadcast_to(c0[None], (num_samples,) + c0.shape)
    if d0 is None:
        d = wavefront(c, jnp.broadcast_to(seeds[None], (num_samples, 2, 2)), sweeps, check, impl)
        return with_fields(maps, d), d, c
    d0 = d0.astype(jnp.float32)[None]
    rest = num_samples - 1 if g.route_noise > 0 else 0
    if rest:
        more = wavefront(c[1:], jnp.broadcast_to(seeds[None], (rest, 2, 2)), sweeps, check, impl)
        d = jnp.concatenate([d0, more])
    else:
        d = jnp.broadcast_to(d0, (num_samples,) + d0.shape[1:])
    return with_fields(maps, d), d, c


def _route_path(model_cfg: ModelConfig, horizon: int, d_goal, cost, seeds, start, goal):
    """One sample's field to the goal d_goal [h, w], its step costs [h, w, 8], the seeds
    [2, 2] and start, goal [2] (network frame) -> [horizon, 2] network frame: the start, the
    centres of the cells of :func:`dippest_jax.model.networks.trace_route` and the goal,
    resampled along their length at one network pixel a point (fewer points where the route
    is longer than the horizon allows) and padded by repeating the goal, as the training
    paths are (``guidance.route_start``)."""
    h, w = d_goal.shape
    hh, ww = model_cfg.layout.image_size
    cells = trace_route(d_goal, cost, seeds).astype(jnp.float32)
    centres = (cells + 0.5) * jnp.array([ww / w, hh / h], jnp.float32) - 0.5  # network pixels
    poly = jnp.concatenate(
        [net_to_pixels(model_cfg, start)[None], centres, net_to_pixels(model_cfg, goal)[None]]
    )
    # spaced and padded as training.data.shortest.resample spaces the training paths (a layer
    # above this one: docs/architecture.md)
    s = jnp.concatenate(
        [jnp.zeros(1), jnp.cumsum(jnp.linalg.norm(jnp.diff(poly, axis=0), axis=-1))]
    )
    n = jnp.minimum(jnp.ceil(s[-1]).astype(jnp.int32) + 1, horizon)
    u = jnp.minimum(jnp.arange(horizon) * s[-1] / jnp.maximum(n - 1, 1), s[-1])
    path = jnp.stack([jnp.interp(u, s, poly[:, 0]), jnp.interp(u, s, poly[:, 1])], -1)
    return pixels_to_net(model_cfg, path)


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
