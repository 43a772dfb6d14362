"""The whole reverse diffusion process as one jitted function.

``sample`` is written for one problem and one sample (``_denoise_one``, a ``lax.scan`` over the
scheduler's timesteps) and vmapped twice, over ``num_samples`` and over problems. The image is
encoded once per problem, outside the sample vmap.

Horizon T is a static bucket: a multiple of 8 and of the U-Net's downsampling factor; each
distinct T compiles once.

Endpoint inpainting (``inpaint=True``): after the initial draw and after every reverse step the
first point is overwritten with the start and the last with the goal (in the network frame), so
the returned path always begins and ends exactly at the endpoints. With ``inpaint=False`` the
network alone is responsible for reaching them (it is conditioned on both).

Randomness: ``keys`` holds one key per problem; problem b's samples use only ``keys[b]``, so a
batched call equals a loop of single-problem calls with the same keys, and problems in a batch
get independent noise.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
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
    SchedulerState,
    alphas_at,
    ddim_step,
    ddpm_step,
    make_scheduler,
    pred_x0,
)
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
from dippest_jax.model.networks import CONV_IMPLS as NET_CONV_IMPLS

HORIZON_MULTIPLE = 8
# the sampler's ways of computing the U-Net: the network's convolutions ("xla", "matmul") or the
# whole denoising step in fused Pallas kernels ("pallas", dippest_jax.model.fused; GPU)
CONV_IMPLS = (*NET_CONV_IMPLS, "pallas")


@dataclass(frozen=True)
class SamplerConfig:
    scheduler: str = "ddim"  # "ddim" or "ddpm"
    steps: int = 10  # inference steps (<= num_train_timesteps)
    horizon: int = 64  # T, a multiple of 8
    num_samples: int = 1
    inpaint: bool = False
    eta: float = 0.0  # DDIM only
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    unroll: int = 1  # lax.scan unroll factor over denoising steps (a speed knob, same result)
    # Speed knobs with the same result up to float rounding: compute the step embedding and
    # every block's FiLM vector for all steps before the loop (they do not depend on x_t), and
    # how 1-D convolutions are computed ("xla": XLA's convolution, cuDNN on GPU; "matmul":
    # stacked taps x one GEMM; "pallas": the whole step in fused Pallas kernels, GPU; "auto":
    # on a GPU "pallas" for calls of up to AUTO_PALLAS_MAX_ROWS path points (batch x
    # num_samples x horizon) that can take it, "matmul" up to AUTO_MATMUL_MAX_ROWS, where each
    # measured faster, "xla" above that and on other backends; see resolve_conv_impl).
    hoist_film: bool = True
    conv_impl: str = "auto"
    # Two more such knobs, off by default until measured on a GPU: the U-Net's transposed
    # convolutions (upsampling) as one GEMM each ("matmul"), and one-pass GroupNorm variance
    # (one reduction instead of two per norm). Both apply to the hoisted loop only.
    upsample_impl: str = "xla"
    fast_norm: bool = False
    # obstacle-cost guidance (dippest_jax.diffusion.guidance; scale 0 = off): needs cost maps in
    # the call
    guidance: GuidanceConfig = GuidanceConfig()

    def replace(self, **changes) -> SamplerConfig:
        return dataclasses.replace(self, **changes)


def make_sampler_scheduler(scfg: SamplerConfig) -> SchedulerState:
    return make_scheduler(
        scfg.scheduler,
        scfg.steps,
        scfg.num_train_timesteps,
        beta_schedule=scfg.beta_schedule,
        clip_sample=scfg.clip_sample,
    )


def check_sampler_config(model_cfg: ModelConfig, scfg: SamplerConfig) -> None:
    if scfg.scheduler not in ("ddim", "ddpm"):
        raise ValueError(f"scheduler: expected 'ddim' or 'ddpm', got {scfg.scheduler!r}")
    if not isinstance(scfg.steps, int) or not 1 <= scfg.steps <= scfg.num_train_timesteps:
        raise ValueError(
            f"steps: expected an int in [1, {scfg.num_train_timesteps}], got {scfg.steps!r}"
        )
    mult = max(HORIZON_MULTIPLE, model_cfg.unet.downsample_factor)
    if not isinstance(scfg.horizon, int) or scfg.horizon <= 0 or scfg.horizon % mult:
        raise ValueError(f"horizon: expected a positive multiple of {mult}, got {scfg.horizon!r}")
    if not isinstance(scfg.num_samples, int) or scfg.num_samples < 1:
        raise ValueError(f"num_samples: expected an int >= 1, got {scfg.num_samples!r}")
    if scfg.eta < 0:
        raise ValueError(f"eta: expected >= 0, got {scfg.eta}")
    if scfg.upsample_impl not in NET_CONV_IMPLS:
        raise ValueError(
            f"upsample_impl: expected one of {NET_CONV_IMPLS}, got {scfg.upsample_impl!r}"
        )
    if scfg.conv_impl not in ("auto", *CONV_IMPLS):
        raise ValueError(
            f"conv_impl: expected 'auto' or one of {CONV_IMPLS}, got {scfg.conv_impl!r}"
        )
    if scfg.conv_impl == "pallas":
        if model_cfg.unet.local_dim:
            raise ValueError(
                "conv_impl: 'pallas' (the fused step) does not read local map features; "
                "this model has them (cfg.local): use 'auto', 'matmul' or 'xla'"
            )
        if not scfg.hoist_film:
            raise ValueError("conv_impl: 'pallas' needs hoist_film=True (it reads the FiLM table)")
        fused.check_config(model_cfg.unet, scfg.horizon)
    check_guidance_config(scfg.guidance)


# "auto" picks GEMM convolutions on GPU up to this many path points per U-Net call. Measured on
# H100s (docs/benchmarks.md): GEMM convolutions were faster at 64 points (paper-size network,
# batch 1: 46.5 vs 67.0 ms DDPM-100), ~512 (the DiPPeST frame of one environment, 4 candidates:
# 4.0 vs 9.0 ms DDIM-10) and level at 65,536 (batch 1024 x T 64: 140.4 vs 145.2 ms); cuDNN's
# were faster at 524,288 (1,024 environments x 4 candidates x 128 points, the width-32 network:
# 116.4 vs 205.8 ms), where stacking the taps of narrow layers costs more memory traffic than
# the GEMM saves. The threshold sits between the last two measured points.
AUTO_MATMUL_MAX_ROWS = 131_072


# ... and the fused Pallas step (when the call can take it: see ``fused.supports``) up to this
# many path points. Measured on an H100 at the DiPPeST frame of one environment (4 candidates
# of 64 points, 256 rows), same call: 3.37 against 3.90 ms DDIM-10 and 21.6 against 28.9 ms
# DDPM-100 (session 11, docs/benchmarks.md), and a lone step of 4 paths at 32 and 128 points
# (128 / 512 rows): 168.9 / 235.7 against 238.2 / 325.3 us.
AUTO_PALLAS_MAX_ROWS = 512
# ... for networks no wider than this: the shipped (64, 128, 256) U-Net. The paper-size
# (256, 512, 1024) one was slower fused at batch 1 (session 13, H100, same call: 47.9 / 6.01
# against 45.4 / 5.53 ms DDPM-100 / DDIM-10 with GEMM convolutions)
AUTO_PALLAS_MAX_WIDTH = 256


def resolve_conv_impl(
    conv_impl: str,
    rows: int | None = None,
    backend: str | None = None,
    pallas_ok: bool = False,
) -> str:
    """ "auto" on a GPU (``backend``; None: the default one) -> "pallas" for calls of at most
    ``AUTO_PALLAS_MAX_ROWS`` path points (``rows`` = batch x num_samples x horizon) that can
    take the fused step (``pallas_ok``), else "matmul" up to ``AUTO_MATMUL_MAX_ROWS`` (None: not
    known, counted as small), else "xla"; "xla" elsewhere. Other values are returned unchanged."""
    if conv_impl != "auto":
        return conv_impl
    if (backend or jax.default_backend()) != "gpu":
        return "xla"
    if pallas_ok and rows is not None and rows <= AUTO_PALLAS_MAX_ROWS:
        return "pallas"
    return "matmul" if rows is None or rows <= AUTO_MATMUL_MAX_ROWS else "xla"


def pallas_ok(model_cfg: ModelConfig, horizons, hoist_film: bool = True) -> bool:
    """Whether "auto" may pick the fused Pallas step for sampling at each of ``horizons`` (an int
    or several): hoisted FiLM, a network and horizons ``fused.check_config`` accepts, and levels
    no wider than ``AUTO_PALLAS_MAX_WIDTH`` (the widths it was measured at)."""
    hs = (horizons,) if isinstance(horizons, int) else tuple(horizons)
    unet = model_cfg.unet
    narrow = max(unet.down_dims) <= AUTO_PALLAS_MAX_WIDTH
    plain = not unet.local_dim  # the fused step reads no local map features
    return hoist_film and narrow and plain and all(fused.supports(unet, h) for h in hs)


def _step_film(model_cfg, scfg, sched, params, cond):
    """cond [D] -> {block: [S, n]}, the FiLM vectors of every denoising step (or None)."""
    if not scfg.hoist_film:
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


def _update(model_cfg, scfg, sched, start, goal, field, x, eps, t, noise):
    """One reverse step of one sample after the network: guidance (when on), the scheduler's
    update and inpainting. x, eps, noise [T, 2] (noise: this step's, from ``_init_noise``;
    None when the scheduler draws none)."""
    if scfg.guidance.on:
        size = field.shape[:2]
        to_px = lambda n: net_to_pixels(model_cfg, n, size)
        to_net = lambda p: pixels_to_net(model_cfg, p, size)
        a_t = alphas_at(sched, t)[0]
        x0 = pred_x0(sched, eps, t, x, a_t)
        eps = guide_eps(scfg.guidance, field, x0, x, a_t, to_px, to_net)
    if scfg.scheduler == "ddpm":
        x = ddpm_step(sched, eps, t, x, noise)
    elif scfg.eta > 0:
        x = ddim_step(sched, eps, t, x, scfg.eta, noise)
    else:
        x = ddim_step(sched, eps, t, x)
    return _pin(scfg, start, goal, x)


def _pin(scfg, start, goal, x):
    return x.at[0].set(start).at[-1].set(goal) if scfg.inpaint else x


def _init_noise(scfg, start, goal, key, n_steps: int, predraw: bool = False):
    """One sample's initial path and what its reverse steps draw their noise from, from its
    key: None when they draw none (DDIM with eta 0), else the steps' keys [n_steps], or with
    ``predraw`` their noise [n_steps, T, 2] drawn here, before the loop, in one call (the same
    values; fewer kernels a step, n_steps x T x 2 floats of memory a sample: the fused loop's
    small calls use it)."""
    k_init, k_steps = jax.random.split(key)
    x = _pin(scfg, start, goal, jax.random.normal(k_init, (scfg.horizon, 2), jnp.float32))
    if scfg.scheduler != "ddpm" and scfg.eta == 0:
        return x, None
    keys = jax.random.split(k_steps, n_steps)
    return x, jax.vmap(partial(_draw, scfg))(keys) if predraw else keys


def _draw(scfg, key):
    """A step's standard-normal noise for one sample [T, 2]."""
    return jax.random.normal(key, (scfg.horizon, 2), jnp.float32)


def _denoise_one(
    model_cfg, scfg, sched, params, cond, film, start, goal, field, key, local_map=None
):
    """cond [D], film (from ``_step_film``), start/goal [2], field [H, W, 2] (the gradient of
    guidance's cost map, or None), key, local_map [h, w, C] (models with local map features:
    sampled at the waypoints every step) -> path [T, 2] (network frame). ``params`` are the
    loop's weights (``_loop_params`` when FiLM is hoisted)."""
    impl = scfg.conv_impl  # resolved for the whole call in sample_from_cond
    x, step_keys = _init_noise(scfg, start, goal, key, sched.timesteps.shape[0])

    def step(x, inp):
        t, k, f = inp
        z = None if k is None else _draw(scfg, k)
        loc = None if local_map is None else local_features(model_cfg, local_map[None], x[None])
        if f is None:
            eps = predict_noise_from_cond(model_cfg, params, x[None], t[None], cond[None], loc)[0]
        else:
            f = {name: v[None] for name, v in f.items()}
            eps = predict_noise_from_film(
                model_cfg, params, x[None], f, impl, scfg.upsample_impl, scfg.fast_norm, loc
            )[0]
        return _update(model_cfg, scfg, sched, start, goal, field, x, eps, t, z), None

    x, _ = jax.lax.scan(step, x, (sched.timesteps, step_keys, film), unroll=scfg.unroll)
    return x


def _denoise_fused(model_cfg, scfg, sched, fparams, film, start, goal, field, keys):
    """``_denoise_one`` for all of a problem's samples at once (keys [S]) with the U-Net in
    fused Pallas kernels (``conv_impl="pallas"``): the same noise, the same updates."""
    n_steps = sched.timesteps.shape[0]
    init = partial(_init_noise, scfg, start, goal, n_steps=n_steps, predraw=True)
    x, noise = jax.vmap(init)(keys)
    noise = None if noise is None else jnp.swapaxes(noise, 0, 1)  # [steps, samples, T, 2]
    if fused.FUSED_TAIL and not scfg.guidance.on:
        return _denoise_fused_tail(model_cfg, scfg, sched, fparams, film, start, goal, x, noise)
    dt = jnp.dtype(model_cfg.compute_dtype)
    upd = jax.vmap(partial(_update, model_cfg, scfg, sched, start, goal, field), (0, 0, None, 0))

    def step(x, inp):
        t, z, i = inp
        eps = fused.unet_eps(model_cfg.unet, fparams, x, film, i[None], dtype=dt)
        return upd(x, eps, t, z), None

    xs = (sched.timesteps, noise, jnp.arange(n_steps, dtype=jnp.int32))
    x, _ = jax.lax.scan(step, x, xs, unroll=scfg.unroll)
    return x


def _denoise_fused_tail(model_cfg, scfg, sched, fparams, film, start, goal, x, noise):
    """The fused loop with each step's update in a kernel of its own (``fused.FUSED_TAIL``):
    the loop carries the paths' layout buffer; x [S, T, 2] initial paths, noise [steps, S, T, 2]
    or None."""
    t = scfg.horizon
    dt = jnp.dtype(model_cfg.compute_dtype)
    pad = lambda a: jnp.pad(a, [(0, 0)] * (a.ndim - 1) + [(0, fused.IN_PAD - a.shape[-1])])
    coef = fused.step_coefficients(sched, scfg.eta, scfg.scheduler == "ddpm")
    pins = jnp.broadcast_to(pad(jnp.stack([start, goal]))[None], (x.shape[0], 2, fused.IN_PAD))
    z = None
    if noise is not None:  # [steps, S, rows, IN_PAD], rows past T zero
        z = pad(noise)
        z = jnp.pad(z, ((0, 0), (0, 0), (0, fused.rows_of(t) - t), (0, 0)))
    clip = sched.clip_sample_range if sched.clip_sample else None

    def step(xb, i):
        kw = dict(z=z, clip=clip, inpaint=scfg.inpaint, dtype=dt)
        xb = fused.denoise_step(model_cfg.unet, fparams, xb, t, film, i[None], coef, pins, **kw)
        return xb, None

    xb = fused.to_layout(x, fused.IN_PAD)
    steps = jnp.arange(sched.timesteps.shape[0], dtype=jnp.int32)
    xb, _ = jax.lax.scan(step, xb, steps, unroll=scfg.unroll)
    return fused.from_layout(xb, t)[..., : x.shape[-1]]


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
    cond, local_maps = encode_problem(model_cfg, params, images, starts, goals)
    return sample_from_cond(
        model_cfg, scfg, params, cond, starts, goals, keys, costs, local_maps=local_maps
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
    rows = cond.shape[0] * scfg.num_samples * scfg.horizon  # under an outer vmap: per call
    ok = pallas_ok(model_cfg, scfg.horizon, scfg.hoist_film)
    impl = resolve_conv_impl(scfg.conv_impl, rows, pallas_ok=ok)
    scfg = scfg.replace(conv_impl=impl)
    sched = make_sampler_scheduler(scfg)
    loop_params = _loop_params(model_cfg, params) if scfg.hoist_film else params

    if scfg.conv_impl == "pallas":
        fparams = fused.prepare_params(loop_params["unet"])

    def one_problem(cond, start, goal, field, key, local_map):
        keys_s = jax.random.split(key, scfg.num_samples)
        film = _step_film(model_cfg, scfg, sched, params, cond)
        if scfg.conv_impl == "pallas":
            return _denoise_fused(model_cfg, scfg, sched, fparams, film, start, goal, field, keys_s)
        fn = partial(
            _denoise_one, model_cfg, scfg, sched, loop_params, cond, film, start, goal, field
        )
        return jax.vmap(fn, (0, None))(keys_s, local_map)

    fields = jax.vmap(gradient_field)(costs) if scfg.guidance.on else None  # once per call
    return jax.vmap(one_problem)(cond, starts, goals, fields, keys, local_maps)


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
