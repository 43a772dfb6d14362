"""Pure functions over (config, params): initialise, encode, predict noise, map coordinates.

``params`` is ``{"encoder": ..., "unet": ...}`` (either part may be absent when the config has
no such part). All functions take batched inputs; the sampler vmaps over problems and samples.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from dippest_jax._checks import check_array, check_batch, check_range, is_concrete
from dippest_jax.model.config import ModelConfig, cond_dim
from dippest_jax.model.networks import (
    CONV_IMPLS,
    ConditionalUnet1D,
    LocalHead,
    ResNetEncoder,
    first_map,
)


def _dtype(cfg: ModelConfig):
    return jnp.dtype(cfg.compute_dtype)


def _encoder(cfg: ModelConfig, conv_impl: str = "xla", return_maps: bool = False) -> ResNetEncoder:
    if cfg.encoder is None:
        raise ValueError("cfg.encoder: this model has no image encoder")
    if conv_impl not in CONV_IMPLS:
        raise ValueError(f"conv_impl: expected one of {CONV_IMPLS}, got {conv_impl!r}")
    return ResNetEncoder(cfg.encoder, _dtype(cfg), conv_impl, return_maps)


def _local_head(
    cfg: ModelConfig,
    conv_impl: str = "xla",
    with_cost: bool = False,
    wave_check: int = 0,
    wave_impl: str = "xla",
) -> LocalHead:
    return LocalHead(
        cfg.local, cfg.encoder.group_size, _dtype(cfg), conv_impl, with_cost, wave_check,
        wave_impl,
    )  # fmt: skip


def image_channels(cfg: ModelConfig) -> int:
    """Channels of the encoder's input: RGB, plus the start and goal heatmaps when
    ``cfg.local.endpoints``."""
    return 3 + (2 if cfg.local is not None and cfg.local.endpoints else 0)


def _unet(cfg: ModelConfig, conv_impl: str = "xla") -> ConditionalUnet1D:
    if cfg.unet is None:
        raise ValueError("cfg.unet: this model has no noise-prediction network")
    if conv_impl not in CONV_IMPLS:
        raise ValueError(f"conv_impl: expected one of {CONV_IMPLS}, got {conv_impl!r}")
    return ConditionalUnet1D(cfg.unet, _dtype(cfg), conv_impl)


def init_params(cfg: ModelConfig, key: jax.Array) -> dict:
    """Random float32 parameters for every part of ``cfg`` (one jitted call: Flax's eager
    ``init`` runs op by op, which takes tens of seconds on a CPU for the ResNet)."""
    return _jitted_init(cfg)(key)


@functools.lru_cache(maxsize=32)
def _jitted_init(cfg: ModelConfig):
    return jax.jit(functools.partial(_init_params, cfg))


def _init_params(cfg: ModelConfig, key: jax.Array) -> dict:
    k_enc, k_unet = jax.random.split(key)
    h, w = cfg.layout.image_size
    params = {}
    if cfg.encoder is not None:
        img = jnp.zeros((1, h, w, image_channels(cfg)))
        params["encoder"] = _encoder(cfg).init(k_enc, img)["params"]
    if cfg.local is not None:
        _, maps = _encoder(cfg, return_maps=True).apply({"params": params["encoder"]}, img)
        k_loc = jax.random.fold_in(k_enc, 1)
        seeds = jnp.zeros((1, 2, 2), jnp.int32)
        params["local"] = _local_head(cfg).init(k_loc, maps, seeds, img)["params"]
    if cfg.unet is not None:
        u = cfg.unet
        t = 2 * u.downsample_factor
        params["unet"] = _unet(cfg).init(
            k_unet,
            jnp.zeros((1, t, u.input_dim + u.local_dim)),
            jnp.zeros((1,), jnp.int32),
            jnp.zeros((1, u.global_cond_dim)),
        )["params"]
    return params


def encode_image(
    cfg: ModelConfig,
    params: dict,
    image: jax.Array,
    conv_impl: str = "xla",
) -> jax.Array:
    """image [B, H, W, 3] float32 in [0, 1] (H, W = layout.image_size) -> [B, encoder.out_dim].

    ``conv_impl`` ("xla": cuDNN on GPU; "matmul": each convolution as one GEMM) changes how,
    not what, it computes (up to float rounding); see ``networks.Conv2D``."""
    h, w = cfg.layout.image_size
    check_array("image", image, 4, (None, h, w, 3), kind="float")
    check_range("image", image, 0.0, 1.0)
    if cfg.local is not None:
        raise ValueError(
            "encode_image: this model has local map features; use encode_problem(cfg, params, "
            "image, start, goal)"
        )
    if cfg.layout.image_input != "rgb":
        raise ValueError(
            f"encode_image: this model reads the image relative to its floor "
            f"(layout.image_input={cfg.layout.image_input!r}), which needs the start and the "
            "goal; use encode_problem(cfg, params, image, start, goal)"
        )
    return _encoder(cfg, conv_impl).apply({"params": params["encoder"]}, image)


def endpoint_heatmaps(cfg: ModelConfig, start, goal) -> jax.Array:
    """start, goal [B, 2] network frame -> [B, H, W, 2] Gaussian heatmaps (``local.sigma`` px)
    of the start and the goal on the network's input grid."""
    h, w = cfg.layout.image_size
    yy, xx = jnp.mgrid[0:h, 0:w]
    xx, yy = xx.astype(jnp.float32), yy.astype(jnp.float32)
    s2 = 2.0 * cfg.local.sigma**2

    def heat(p):  # p [B, 2] net frame -> [B, H, W]
        px = net_to_pixels(cfg, p)
        d2 = (xx[None] - px[:, 0, None, None]) ** 2 + (yy[None] - px[:, 1, None, None]) ** 2
        return jnp.exp(-d2 / s2)

    return jnp.stack([heat(start), heat(goal)], axis=-1)


# luminance weights (ITU-R BT.601, as validity.free_mask_from_image), the least contrast that
# floor_relative stretches to full range, and its ramp: a pixel within FLOOR_RAMP[0] of the
# image's contrast from the floor reads as floor, beyond FLOOR_RAMP[1] as obstacle
LUMA = (0.299, 0.587, 0.114)
FLOOR_MIN_CONTRAST = 0.25
FLOOR_RAMP = (1 / 3, 2 / 3)


def floor_relative(cfg: ModelConfig, image, start, goal) -> jax.Array:
    """image [B, H, W, 3] float in [0, 1], start/goal [B, 2] network frame -> [B, H, W, 3]:
    every pixel's luminance distance from the floor's, r = |L - L_floor| / m with m = max(the
    image's largest such distance, FLOOR_MIN_CONTRAST), as v = 1 - ramp(r) in all three
    channels, ramp rising linearly from 0 at r = FLOOR_RAMP[0] to 1 at FLOOR_RAMP[1]. L_floor is
    the mean luminance of the start and the goal pixels (nearest pixel), which a valid problem
    has on free floor. A black-and-white map (free white, obstacles black) maps to itself; a
    colourised one to its occupancy whatever its colours, floor patterns of less than a third of
    the obstacles' contrast vanishing. v > 0.5 exactly where r < 0.5
    (:func:`dippest_jax.planning.validity.free_mask_floor_relative`). A start and a goal on
    obstacle pixels invert the map (a problem the planner's validity check rejects anyway)."""
    h, w = cfg.layout.image_size
    img = image.astype(jnp.float32)
    lum = img @ jnp.asarray(LUMA, jnp.float32)  # [B, H, W]
    b = jnp.arange(lum.shape[0])

    def at(p):  # [B, 2] network frame -> [B] luminance of the nearest pixel
        px = jnp.round(net_to_pixels(cfg, p.astype(jnp.float32)))
        x = jnp.clip(px[:, 0], 0, w - 1).astype(jnp.int32)
        y = jnp.clip(px[:, 1], 0, h - 1).astype(jnp.int32)
        return lum[b, y, x]

    floor = 0.5 * (at(start) + at(goal))
    d = jnp.abs(lum - floor[:, None, None])
    m = jnp.maximum(jnp.max(d, axis=(1, 2)), FLOOR_MIN_CONTRAST)
    lo, hi = FLOOR_RAMP
    v = 1.0 - jnp.clip((d / m[:, None, None] - lo) / (hi - lo), 0.0, 1.0)
    return jnp.broadcast_to(v[..., None], img.shape).astype(image.dtype)


def encode_problem(
    cfg: ModelConfig,
    params: dict,
    image,
    start,
    goal,
    conv_impl: str = "xla",
    with_fields: bool = False,
    with_costs: bool = False,
    wave_check: int = 0,
    wave_impl: str = "xla",
):
    """image [B, H, W, 3] float in [0, 1], start/goal [B, 2] network frame -> (global_cond
    [B, D], local_map [B, h, w, C] or None without ``cfg.local``); with ``with_fields`` also
    the distance-field head's output [B, h, w, 2] (or None); with ``with_costs`` also, for a
    model with ``cfg.local.propagate``, its wavefront's input (step costs [B, h, w, 8], seeds
    [B, 2, 2]; :func:`dippest_jax.model.networks.wavefront`), else None. Everything the sampler
    needs of a problem, computed once per problem. ``wave_check``: the wavefront's early stop
    (:func:`dippest_jax.model.networks.wavefront`; the same result for every value);
    ``wave_impl`` its sweeps' implementation ("xla" or "pallas"; the same fields)."""
    h, w = cfg.layout.image_size
    check_array("image", image, 4, (None, h, w, 3), kind="float")
    check_range("image", image, 0.0, 1.0)
    check_array("start", start, 2, (None, 2), kind="float")
    check_array("goal", goal, 2, (None, 2), kind="float")
    check_batch(("image", "start", "goal"), image, start, goal)
    if cfg.layout.image_input == "floor":
        image = floor_relative(cfg, image, start, goal)
    if cfg.local is None:
        feature = _encoder(cfg, conv_impl).apply({"params": params["encoder"]}, image)
        cond = make_global_cond(cfg, feature, start, goal)
        return (cond, None) + (None,) * (with_fields + with_costs)
    x = image
    if cfg.local.endpoints:
        x = jnp.concatenate([image, endpoint_heatmaps(cfg, start, goal)], axis=-1)
    enc = _encoder(cfg, conv_impl, return_maps=True)
    pooled, maps = enc.apply({"params": params["encoder"]}, x)
    seeds = None
    if cfg.local.propagate:
        fh, fw = x.shape[1:3] if cfg.local.stride == 1 else maps[first_map(cfg.local)].shape[1:3]
        seeds = endpoint_cells(cfg, start, goal, fh, fw)
    want_cost = with_costs and bool(cfg.local.propagate)
    head = _local_head(cfg, conv_impl, want_cost, wave_check, wave_impl)
    local, fields, *cost = head.apply({"params": params["local"]}, maps, seeds, x)
    cond = make_global_cond(cfg, pooled, start, goal)
    out = (cond, local) + ((fields,) if with_fields else ())
    if with_costs:
        out = out + (((cost[0], seeds) if want_cost else None),)
    return out


def bilinear(fmap, pts) -> jax.Array:
    """fmap [h, w, C], pts [T, 2] (x = column, y = row, in cells of ``fmap``) -> [T, C]: the
    bilinear interpolation of fmap at every point, points outside clamped to the border."""
    h, w, _ = fmap.shape
    x = jnp.clip(pts[:, 0], 0.0, w - 1.0)
    y = jnp.clip(pts[:, 1], 0.0, h - 1.0)
    x0 = jnp.clip(jnp.floor(x), 0, max(w - 2, 0)).astype(jnp.int32)
    y0 = jnp.clip(jnp.floor(y), 0, max(h - 2, 0)).astype(jnp.int32)
    x1 = jnp.minimum(x0 + 1, w - 1)
    y1 = jnp.minimum(y0 + 1, h - 1)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    top = fmap[y0, x0] * (1 - fx) + fmap[y0, x1] * fx
    bot = fmap[y1, x0] * (1 - fx) + fmap[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def feature_cells(cfg: ModelConfig, x, h: int, w: int) -> jax.Array:
    """x [..., 2] network frame -> [..., 2] (x, y) cells of an h x w feature map: a
    network-input pixel p lies at cell (p + 0.5) * h / H - 0.5 (pixel-centre alignment)."""
    hh, ww = cfg.layout.image_size
    return (net_to_pixels(cfg, x) + 0.5) * jnp.array([w / ww, h / hh], jnp.float32) - 0.5


def endpoint_cells(cfg: ModelConfig, start, goal, h: int, w: int) -> jax.Array:
    """start, goal [B, 2] network frame -> [B, 2, 2] int32: the nearest cells (x, y) of an
    h x w feature map to the start and the goal (:func:`feature_cells`), clipped to the map:
    where a propagating head seeds its wavefronts."""
    ends = jnp.stack([start, goal], axis=1).astype(jnp.float32)
    hi = jnp.array([w - 1, h - 1])
    return jnp.clip(jnp.round(feature_cells(cfg, ends, h, w)), 0, hi).astype(jnp.int32)


def local_features(cfg: ModelConfig, local_map, x) -> jax.Array:
    """local_map [B, h, w, C] (from :func:`encode_problem`), x [B, T, 2] network frame ->
    [B, T, C]: the map bilinearly sampled at every waypoint (at :func:`feature_cells`)."""
    h, w = local_map.shape[1:3]
    return jax.vmap(bilinear)(local_map.astype(jnp.float32), feature_cells(cfg, x, h, w))


def make_global_cond(cfg: ModelConfig, image_feature, start, goal) -> jax.Array:
    """concat(parts in layout.cond_order): image_feature [B, F], start/goal [B, 2] network frame."""
    parts = {"image": image_feature, "start": start, "goal": goal}
    return jnp.concatenate([parts[p].astype(jnp.float32) for p in cfg.layout.cond_order], -1)


def global_cond(cfg: ModelConfig, params: dict, image, start, goal) -> jax.Array:
    """image [B, H, W, 3] in [0, 1], start/goal [B, 2] network frame -> [B, global_cond_dim]."""
    return encode_problem(cfg, params, image, start, goal)[0]


def _check_local(cfg: ModelConfig, x_t, local) -> None:
    want = cfg.unet.local_dim
    if want and local is None:
        raise ValueError(
            f"local: this model reads {want} local map features per waypoint "
            "(model.local_features); got none"
        )
    if not want and local is not None:
        raise ValueError("local: this model has no local map features (cfg.local is None)")
    if want:
        check_array("local", local, 3, (x_t.shape[0], x_t.shape[1], want), kind="float")


def _with_local(x_t, local):
    return x_t if local is None else jnp.concatenate([x_t, local.astype(x_t.dtype)], axis=-1)


def predict_noise_from_cond(
    cfg: ModelConfig, params: dict, x_t, k, global_cond, local=None
) -> jax.Array:
    """x_t [B, T, 2] network frame, k [B] int diffusion step, global_cond [B, D] -> eps [B, T, 2].
    local [B, T, C]: the local map features at x_t (:func:`local_features`), for models with
    ``cfg.local``.

    T must be a multiple of ``cfg.unet.downsample_factor``.
    """
    u = cfg.unet
    if u is None:
        raise ValueError("cfg.unet: this model has no noise-prediction network")
    check_array("x_t", x_t, 3, (None, None, u.input_dim), kind="float")
    if x_t.shape[1] % u.downsample_factor:
        raise ValueError(
            f"x_t: horizon T={x_t.shape[1]} must be a multiple of {u.downsample_factor} "
            f"(2 ** (len(down_dims) - 1))"
        )
    check_array("k", k, 1, (x_t.shape[0],), kind="int")
    check_array("global_cond", global_cond, 2, (x_t.shape[0], u.global_cond_dim), kind="float")
    if is_concrete(k):
        check_range("k", k, 0, 10**6)
    _check_local(cfg, x_t, local)
    return _unet(cfg).apply({"params": params["unet"]}, _with_local(x_t, local), k, global_cond)


def film_table(cfg: ModelConfig, params: dict, k, global_cond) -> dict:
    """Every conditional block's FiLM vector ``Dense(mish(concat(step_mlp(k), global_cond)))``.

    k [B] int, global_cond [B, D] -> {block name: [B, n]} (n = 2 * features with scale+bias FiLM,
    else features). These depend only on the diffusion step and the conditioning, not on x_t, so
    the sampler computes them for all of its (known) steps at once, before the denoising loop,
    and passes them to :func:`predict_noise_from_film`; the result equals
    :func:`predict_noise_from_cond` up to float rounding.
    """
    return _unet(cfg).apply({"params": params["unet"]}, None, k, global_cond, film_only=True)


def predict_noise_from_film(
    cfg: ModelConfig,
    params: dict,
    x_t,
    film: dict,
    conv_impl: str = "xla",
    local=None,
) -> jax.Array:
    """x_t [B, T, 2] network frame, film from :func:`film_table` -> eps [B, T, 2] (unchecked: the
    sampler's inner loop; use :func:`predict_noise_from_cond` for checked calls). local
    [B, T, C]: the local map features at x_t, for models with ``cfg.local``. ``conv_impl``
    changes how, not what, is computed (see ``networks.Conv1D``)."""
    unet = _unet(cfg, conv_impl)
    return unet.apply({"params": params["unet"]}, _with_local(x_t, local), None, None, film)


def predict_noise(cfg: ModelConfig, params: dict, image, start, goal, x_t, k) -> jax.Array:
    """image [B, H, W, 3] float32 in [0, 1]; start/goal [B, 2] and x_t [B, T, 2] in the network
    frame ([-1, 1] for the default layout); k [B] int -> eps [B, T, 2]."""
    h, w = cfg.layout.image_size
    check_array("image", image, 4, (None, h, w, 3), kind="float")
    check_array("x_t", x_t, 3, kind="float")
    check_array("k", k, 1, kind="int")
    check_batch(("image", "x_t", "k"), image, x_t, k)
    cond, local_map = encode_problem(cfg, params, image, start, goal)
    local = None if local_map is None else local_features(cfg, local_map, x_t)
    return predict_noise_from_cond(cfg, params, x_t, k, cond, local)


def pixels_to_net(cfg: ModelConfig, p, size_hw=None) -> jax.Array:
    """Pixel coordinates [..., 2] (x = column, y = row) of an image of ``size_hw`` (default the
    network's image_size) -> the network frame; for "pm1": n = 2 * p / (size - 1) - 1."""
    h, w = size_hw or cfg.layout.image_size
    scale = jnp.array([w - 1, h - 1], jnp.float32)
    n = jnp.asarray(p, jnp.float32) / scale
    if cfg.layout.coord_norm == "pm1":
        n = 2.0 * n - 1.0
    return n[..., ::-1] if cfg.layout.coord_order == "yx" else n


def net_to_pixels(cfg: ModelConfig, n, size_hw=None) -> jax.Array:
    """Inverse of :func:`pixels_to_net`."""
    h, w = size_hw or cfg.layout.image_size
    n = jnp.asarray(n, jnp.float32)
    n = n[..., ::-1] if cfg.layout.coord_order == "yx" else n
    if cfg.layout.coord_norm == "pm1":
        n = (n + 1.0) / 2.0
    return n * jnp.array([w - 1, h - 1], jnp.float32)


__all__ = [
    "bilinear",
    "cond_dim",
    "encode_image",
    "encode_problem",
    "floor_relative",
    "endpoint_heatmaps",
    "image_channels",
    "local_features",
    "film_table",
    "global_cond",
    "init_params",
    "make_global_cond",
    "net_to_pixels",
    "pixels_to_net",
    "predict_noise",
    "predict_noise_from_cond",
    "predict_noise_from_film",
]
