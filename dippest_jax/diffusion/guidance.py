"""Obstacle-cost guidance for the reverse diffusion (an extension; not in the paper).

DiPPeR as trained here barely reads the map (docs/eval_global.md, "Against the targets"). This
module lets the sampler use the map directly: at every reverse step the network's estimate of
the clean path, x0 = clip((x_t - sqrt(1 - a_t) eps) / sqrt(a_t)), in pixels p, takes ``iters``
steps of an elastic band pushed off the obstacles,

    p_i <- p_i - scale * dG(p_i) + smooth * (p_{i+1} - 2 p_i + p_{i-1}),    0 < i < T - 1,

(gradient descent on sum_i G(p_i) + smooth / (2 scale) sum_i |p_{i+1} - p_i|^2; the band term is
stable for smooth < 0.5 and keeps the points evenly spaced, so the segments between them stay
where the points are), endpoints held; then the noise estimate is replaced by the one whose
clean-path estimate is the moved x0',

    eps' = (x_t - sqrt(a_t) x0') / sqrt(1 - a_t),

so the scheduler's own DDIM / DDPM update continues from x0' (x0 guidance; the same form as
classifier guidance, eps - sqrt(1 - a_t) grad log p, with the gradient step taken on x0). G is the
obstacle indicator blurred at a few scales (``sigmas``, pixels of the network's image, scaled to
the caller's image), with the outside of the image counted as obstacle: near an obstacle its
gradient points away from it, and inside a large one towards its nearest edge. dG is G's
gradient by central differences, bilinearly interpolated (:func:`gradient_field`): continuous
in p, so a tiny change of the path (float rounding of a batched call) stays tiny, which the
gradient of a bilinear G, discontinuous at every pixel edge, does not guarantee.

``scale`` 0 (the default everywhere) turns guidance off and leaves the sampler's program as it
was. ``RECOMMENDED_SCALE`` (30) and the other defaults were picked on 150 problems of a
validation seed (3,000,000; neither a training nor the held-out seed) with the shipped
checkpoint, DDIM-10 and inpainting (44.0 % success at 1 sample there with these defaults).
Measured on held-out maps in docs/eval_global.md, "Guidance".
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from dippest_jax.model.config import FIELD_FEATURES

RECOMMENDED_SCALE = 30.0


@dataclass(frozen=True)
class GuidanceConfig:
    scale: float = 0.0  # pixels per unit gradient of G per iteration; 0 = off
    iters: int = 8  # band steps on x0 per reverse step
    smooth: float = 0.2  # the band's step, in [0, 0.5)
    sigmas: tuple[float, ...] = (1.0, 3.0, 8.0)  # blur scales, px of a 100 px image
    # factors of ``scale`` for a problem's samples, cycled: sample i is guided at scale *
    # spread[i % len(spread)] (a factor 0: that sample unguided); () = every sample at scale.
    # Samples of several strengths give the shortest-valid choice of num_samples > 1 short
    # paths where light guidance suffices and valid ones where it takes more.
    spread: tuple[float, ...] = ()
    # weight of the network's own route valley (models with LocalConfig.propagate): the
    # propagated fields' sum d_start + d_goal minus its minimum (cost / 100 px, each field
    # clipped at 4), resized to the cost map and added to G, so that the band is drawn to where
    # the network's least-cost route runs as well as pushed off obstacles (value guidance, as
    # Janner et al., arXiv 2205.09991, guide with a learned value); 0 = off
    route: float = 0.0
    # weight of each waypoint's progress along that route (models with LocalConfig.propagate):
    # with a = d_start and b = d_goal at a waypoint and tau_i = i / (T - 1) its place in the
    # path, the band also descends progress * ((1 - tau_i) a - tau_i b)^2, which is 0 where
    # a / (a + b) = tau_i: interior points are spread along the route in order, as the
    # training paths are, instead of gathering where the valley is deepest; 0 = off
    progress: float = 0.0
    # the most the progress term's field gradients may be, in units of a unit cost's gradient
    # (1 / the image's longer side, per pixel; the fields rise about that fast along a free
    # route). Between two cells of the network's feature map that a wall separates, the fields
    # jump, and their bilinear resize has gradients tens of times steeper there; uncapped,
    # they fling waypoints across a maze. 0 = no cap
    progress_cap: float = 0.0
    # per-sample routes (models with LocalConfig.propagate): every sample of a problem but the
    # first multiplies the network's learned step costs by exp(route_noise * n), n a Gaussian
    # field of unit variance smoothed over route_noise_cells cells of the feature map, and
    # recomputes its fields from them (the wavefront, the local map features the U-Net reads
    # and the route terms above); the first sample keeps the network's own. Each sample then
    # follows the least-cost route of a perturbed cost (perturb-and-MAP, Papandreou & Yuille,
    # ICCV 2011), so a problem's samples spread over the routes the network finds nearly as
    # cheap instead of all taking the one it ranks first; 0 = off (every sample the same
    # fields)
    route_noise: float = 0.0
    route_noise_cells: float = 2.0
    # start every sample from its route (models with LocalConfig.propagate): the least-cost
    # route of the sample's fields (the network's own, or perturbed by route_noise), traced
    # from the start's cell to the goal's (:func:`dippest_jax.model.networks.trace_route`) and
    # resampled at about one network pixel a point as the training paths are, is noised to the
    # timestep this fraction of the reverse process before its end, and only those steps run
    # (SDEdit, Meng et al., arXiv 2108.01073; at least one step). The denoiser and the band
    # then smooth the route's staircase of cells and push it off the obstacles instead of
    # finding its way from noise; 0 = off (every sample from pure noise). A caller's own warm
    # start (the sampler's init_paths) takes precedence
    route_start: float = 0.0

    @property
    def on(self) -> bool:
        return self.scale > 0

    @property
    def per_sample_routes(self) -> bool:
        """Whether the sampler recomputes each sample's fields from the network's step costs
        (``route_noise`` or ``route_start`` with guidance on)."""
        return self.on and (self.route_noise > 0 or self.route_start > 0)

    def route_warm_steps(self, steps: int) -> int | None:
        """The reverse steps run from the route out of ``steps`` (None: ``route_start`` off)."""
        if not (self.on and self.route_start > 0):
            return None
        return max(1, min(steps, round(self.route_start * steps)))


def check_guidance_config(g: GuidanceConfig) -> None:
    if not isinstance(g, GuidanceConfig):
        raise TypeError(f"guidance: expected a GuidanceConfig, got {type(g).__name__}")
    if not np.isfinite(g.scale) or g.scale < 0:
        raise ValueError(f"guidance.scale: expected a finite number >= 0, got {g.scale!r}")
    if not isinstance(g.iters, int) or g.iters < 1:
        raise ValueError(f"guidance.iters: expected an int >= 1, got {g.iters!r}")
    if not 0 <= g.smooth < 0.5:
        raise ValueError(f"guidance.smooth: expected a number in [0, 0.5), got {g.smooth!r}")
    if not g.sigmas or any(not np.isfinite(s) or s <= 0 for s in g.sigmas):
        raise ValueError(f"guidance.sigmas: expected positive numbers, got {g.sigmas!r}")
    if not np.isfinite(g.route) or g.route < 0:
        raise ValueError(f"guidance.route: expected a finite number >= 0, got {g.route!r}")
    if not np.isfinite(g.progress) or g.progress < 0:
        raise ValueError(f"guidance.progress: expected a finite number >= 0, got {g.progress!r}")
    if not np.isfinite(g.progress_cap) or g.progress_cap < 0:
        raise ValueError(
            f"guidance.progress_cap: expected a finite number >= 0, got {g.progress_cap!r}"
        )
    if not np.isfinite(g.route_noise) or g.route_noise < 0:
        raise ValueError(
            f"guidance.route_noise: expected a finite number >= 0, got {g.route_noise!r}"
        )
    if not (np.isfinite(g.route_start) and 0 <= g.route_start <= 1):
        raise ValueError(
            f"guidance.route_start: expected a number in [0, 1], got {g.route_start!r}"
        )
    if not np.isfinite(g.route_noise_cells) or g.route_noise_cells <= 0:
        raise ValueError(
            f"guidance.route_noise_cells: expected a finite number > 0, got {g.route_noise_cells!r}"
        )
    if not isinstance(g.spread, tuple) or any(
        isinstance(f, bool) or not isinstance(f, int | float) or not np.isfinite(f) or f < 0
        for f in g.spread
    ):
        raise ValueError(
            f"guidance.spread: expected a tuple of finite numbers >= 0, got {g.spread!r}"
        )


def as_guidance_config(g) -> GuidanceConfig:
    """``g``: a :class:`GuidanceConfig`, or a number (its ``scale``, the other settings at their
    defaults) -> a checked :class:`GuidanceConfig`."""
    if not isinstance(g, GuidanceConfig):
        if isinstance(g, bool) or not isinstance(g, int | float):
            raise TypeError(f"guidance: expected a number >= 0 or a GuidanceConfig, got {g!r}")
        g = GuidanceConfig(scale=float(g))
    check_guidance_config(g)
    return g


def _gauss(sigma: float) -> np.ndarray:
    r = max(1, int(np.ceil(3 * sigma)))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return (k / k.sum()).astype(np.float32)


def obstacle_cost(free: jax.Array, sigmas=GuidanceConfig.sigmas, ref_size: int = 100) -> jax.Array:
    """free [H, W] bool -> G [H, W] float32: the obstacle indicator (outside the image counted as
    obstacle) blurred by a Gaussian at each of ``sigmas`` (px of a ``ref_size`` image, scaled by
    max(H, W) / ref_size), averaged; 1 deep inside obstacles, 0 far from them."""
    free = jnp.asarray(free)
    if free.ndim != 2:
        raise ValueError(f"free: expected a [H, W] mask, got shape {free.shape}")
    h, w = free.shape
    obst = 1.0 - free.astype(jnp.float32)
    total = jnp.zeros((h, w), jnp.float32)
    for s in sigmas:
        k = _gauss(float(s) * max(h, w) / ref_size)
        r = len(k) // 2
        x = jnp.pad(obst, r, constant_values=1.0)[None, None]
        x = jax.lax.conv_general_dilated(x, jnp.asarray(k)[None, None, :, None], (1, 1), "VALID")
        x = jax.lax.conv_general_dilated(x, jnp.asarray(k)[None, None, None, :], (1, 1), "VALID")
        total = total + x[0, 0]
    return total / len(sigmas)


def _fields_of(local_map: jax.Array) -> jax.Array:
    """[h, w, C] local map of a propagating model -> [h, w, 2]: its clipped fields d_start,
    d_goal (the first two of its last FIELD_FEATURES channels)."""
    c = local_map.shape[-1]
    return local_map[..., c - FIELD_FEATURES : c - FIELD_FEATURES + 2]


def route_cost(local_map: jax.Array, shape: tuple[int, int]) -> jax.Array:
    """local_map [h, w, C] of a propagating model (its channels C - 6 and C - 5: the clipped
    fields from the start and to the goal, :func:`dippest_jax.model.networks.field_features`)
    -> [H, W] = shape: d_start + d_goal minus its minimum, resized (bilinear, pixel centres
    aligned as the waypoints read the map): 0 along the network's least-cost route, rising
    off it."""
    ab = _fields_of(local_map)
    both = ab[..., 0] + ab[..., 1]
    return jax.image.resize(both - jnp.min(both), shape, "linear")


def route_fields(local_map: jax.Array, shape: tuple[int, int], cap: float = 0.0) -> jax.Array:
    """local_map [h, w, C] of a propagating model -> [H, W, 6] = shape: its two clipped fields
    a = d_start and b = d_goal resized as in :func:`route_cost`, then (da/dx, da/dy, db/dx,
    db/dy) per pixel (:func:`gradient_field`): what the progress term of
    ``GuidanceConfig.progress`` reads at the waypoints. ``cap`` > 0: each gradient's length
    at most cap / max(H, W) (``GuidanceConfig.progress_cap``), its direction kept."""
    ab = jax.image.resize(_fields_of(local_map), shape + (2,), "linear")
    grads = [gradient_field(ab[..., 0]), gradient_field(ab[..., 1])]
    if cap > 0:
        most = cap / max(shape)
        norm = lambda v: jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True) + 1e-20)
        grads = [v * jnp.minimum(1.0, most / norm(v)) for v in grads]
    return jnp.concatenate([ab] + grads, -1)


def _progress_grad(f: jax.Array, tau: jax.Array) -> jax.Array:
    """f [T, 6] (:func:`route_fields` sampled at the points), tau [T] -> [T, 2]: the gradient
    of ((1 - tau) a - tau b)^2 in pixels."""
    a, b = f[:, 0:1], f[:, 1:2]
    t = tau[:, None]
    r = (1.0 - t) * a - t * b
    return 2.0 * r * ((1.0 - t) * f[:, 2:4] - t * f[:, 4:6])


def gradient_field(cost: jax.Array) -> jax.Array:
    """G [H, W] -> [H, W, 2]: (dG/dx, dG/dy) per pixel, central differences (one-sided at the
    border)."""
    gy, gx = jnp.gradient(cost)
    return jnp.stack([gx, gy], axis=-1)


def _sample_bilinear(cost: jax.Array, p: jax.Array) -> jax.Array:
    """cost [H, W] or [H, W, C], p [T, 2] pixels (x, y) -> [T] or [T, C]; outside the image:
    the border's value."""
    h, w = cost.shape[:2]
    x = jnp.clip(p[:, 0], 0.0, w - 1.0)
    y = jnp.clip(p[:, 1], 0.0, h - 1.0)
    x0 = jnp.clip(jnp.floor(x), 0, w - 2).astype(jnp.int32)
    y0 = jnp.clip(jnp.floor(y), 0, h - 2).astype(jnp.int32)
    fx, fy = x - x0, y - y0
    if cost.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    c00, c01 = cost[y0, x0], cost[y0, x0 + 1]
    c10, c11 = cost[y0 + 1, x0], cost[y0 + 1, x0 + 1]
    return (1 - fy) * ((1 - fx) * c00 + fx * c01) + fy * ((1 - fx) * c10 + fx * c11)


def route_noise(g: GuidanceConfig, key, num_samples: int, h: int, w: int) -> jax.Array:
    """[num_samples, h, w] float32: each sample's log-cost perturbation under
    ``g.route_noise`` (:class:`GuidanceConfig`): white noise (drawn on a border of the blur's
    radius) blurred by a Gaussian of ``g.route_noise_cells`` cells, rescaled to unit
    variance, times ``g.route_noise``; all zeros for the first sample."""
    k = _gauss(g.route_noise_cells)
    r = len(k) // 2
    z = jax.random.normal(key, (num_samples, h + 2 * r, w + 2 * r), jnp.float32)
    kk = jnp.asarray(k)
    z = jax.lax.conv_general_dilated(z[:, None], kk[None, None, :, None], (1, 1), "VALID")
    z = jax.lax.conv_general_dilated(z, kk[None, None, None, :], (1, 1), "VALID")[:, 0]
    z = z * (g.route_noise / float(np.sum(k * k)))  # the blur's variance is sum(k^2)^2
    return z.at[0].set(0.0)


def sample_scales(g: GuidanceConfig, num_samples: int) -> np.ndarray | None:
    """[num_samples] float32: each sample's scale under ``g.spread``; None without a spread."""
    if not g.spread:
        return None
    f = [g.spread[i % len(g.spread)] for i in range(num_samples)]
    return np.asarray([g.scale * x for x in f], np.float32)


def descend(
    g: GuidanceConfig, field: jax.Array, p: jax.Array, scale=None, unroll: int = 1,
    impl: str = "xla",
) -> jax.Array:  # fmt: skip
    """``g.iters`` band steps of the module docstring, first and last point held:
    field [H, W, 2] (:func:`gradient_field`), or [H, W, 8] with ``g.progress`` (then
    :func:`route_fields` follows), p [T, 2] pixels -> [T, 2] pixels; ``scale`` (a traced
    scalar) in place of ``g.scale``. ``unroll``: the loop's unroll factor (the same result;
    ``ExecConfig.band_unroll``). ``impl`` "pallas": the whole loop in one kernel
    (:mod:`dippest_jax.diffusion.band_pallas`, ``ExecConfig.band_impl``; the same steps, up to
    float rounding)."""
    if impl == "pallas":
        from dippest_jax.diffusion import band_pallas

        return band_pallas.descend(g, field, p, scale)
    if impl != "xla":
        raise ValueError(f"impl: expected 'xla' or 'pallas', got {impl!r}")
    scale = g.scale if scale is None else scale
    t = p.shape[0]
    tau = jnp.arange(1, t - 1, dtype=jnp.float32) / max(t - 1, 1)

    def body(_, q):
        band = q[2:] - 2.0 * q[1:-1] + q[:-2]
        f = _sample_bilinear(field, q[1:-1])
        grad = f[:, :2]
        if g.progress > 0:
            grad = grad + g.progress * _progress_grad(f[:, 2:8], tau)
        step = -scale * grad + g.smooth * band
        return q.at[1:-1].add(step)

    return jax.lax.fori_loop(0, g.iters, body, p, unroll=max(1, min(unroll, g.iters)))


def guide_eps(
    g: GuidanceConfig, field, x0, x_t, a_t, to_px, to_net, scale=None, unroll=1, impl="xla"
):
    """The guided noise estimate eps' of the module docstring (network frame). field: the cost
    map's :func:`gradient_field`; x0: the scheduler's clean-path estimate at this step
    (:func:`dippest_jax.diffusion.schedulers.pred_x0`); to_px / to_net map [T, 2] between the
    network frame and the field's pixels; scale: this sample's (:func:`sample_scales`);
    unroll, impl: :func:`descend`'s."""
    x0_new = to_net(descend(g, field, to_px(x0), scale, unroll, impl))
    return (x_t - jnp.sqrt(a_t) * x0_new) / jnp.sqrt(1.0 - a_t)


__all__ = [
    "RECOMMENDED_SCALE",
    "GuidanceConfig",
    "as_guidance_config",
    "check_guidance_config",
    "descend",
    "gradient_field",
    "guide_eps",
    "obstacle_cost",
    "route_cost",
    "route_fields",
    "route_noise",
    "sample_scales",
]
