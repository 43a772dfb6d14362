"""User-facing global planner: pixel-coordinate problems in, scored pixel paths out.

``load_planner(path=None).plan(images, starts, goals, key)`` resizes each uint8 image to the
network's input size, maps start/goal pixels to the network frame, runs the jitted sampler,
maps the paths back to the caller's pixels and scores every sample on the image (see
:mod:`dippest_jax.planning.validity`). One jitted function per (scheduler, steps, num_samples,
horizon, inpaint, image size) is compiled and cached.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from dippest_jax._checks import check_array, check_batch
from dippest_jax.diffusion.guidance import GuidanceConfig, as_guidance_config, obstacle_cost
from dippest_jax.diffusion.sampler import SamplerConfig, check_sampler_config, sample
from dippest_jax.diffusion.schedulers import NoiseSchedule
from dippest_jax.exec import ExecConfig, check_exec
from dippest_jax.io import checkpoint
from dippest_jax.model import ModelConfig, net_to_pixels, pixels_to_net
from dippest_jax.planning.validity import default_free_masks, score_paths, select_best

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_CHECKPOINT = REPO_ROOT / "checkpoints" / "dipper_wave"
# DiPPeST's local frames: a map-reading network of one U-Net level on 50 px images, for the
# one-environment frame's speed; the frame-0 global plan stays DEFAULT_CHECKPOINT's
DEFAULT_LOCAL_CHECKPOINT = REPO_ROOT / "checkpoints" / "dipper_wave_fast"
CHECKPOINT_ENV = "DIPPEST_CHECKPOINT"
MIN_HORIZON, MAX_HORIZON = 16, 512


@flax.struct.dataclass
class PlanResult:
    """paths [B, T, 2] pixels (x = column, y = row) of the input image: the selected sample;
    valid [B] bool; samples [B, S, T, 2] and sample_valid [B, S]: every sample; length [B]."""

    paths: jax.Array
    valid: jax.Array
    length: jax.Array
    samples: jax.Array
    sample_valid: jax.Array
    sample_length: jax.Array
    sample_free_fraction: jax.Array


def default_horizon(
    starts, goals, image_hw, net_hw, buckets=None, scale: float = 2.0, multiple: int = 8
) -> int:
    """Horizon for a batch: the longest start-goal distance in network pixels times ``scale``
    (room for detours) plus 8, then the smallest of ``buckets`` (the checkpoint's training
    horizons) at least that long, else the largest; with no buckets, rounded up to ``multiple``
    and clipped to [16, 512]. Training paths have <= 1 px spacing and are padded by repeating
    the goal, so T tracks path length and a longer T is safe."""
    sy = (net_hw[0] - 1) / (image_hw[0] - 1)
    sx = (net_hw[1] - 1) / (image_hw[1] - 1)
    d = np.asarray(goals, np.float64) - np.asarray(starts, np.float64)
    need = float(np.max(np.hypot(d[:, 0] * sx, d[:, 1] * sy))) * scale + 8
    if buckets:
        fits = [b for b in sorted(buckets) if b >= need]
        return int(fits[0] if fits else max(buckets))
    t = math.ceil(need / multiple) * multiple
    return int(min(max(t, MIN_HORIZON), MAX_HORIZON))


def prepare_images(cfg: ModelConfig, images_u8) -> jax.Array:
    """[B, H, W, 3] uint8 -> [B, h, w, 3] float32 in [0, 1] at the network's image_size
    (antialiased bilinear resize when the size differs)."""
    b, h, w, _ = images_u8.shape
    nh, nw = cfg.layout.image_size
    img = images_u8.astype(jnp.float32) / 255.0
    if (h, w) != (nh, nw):
        img = jnp.clip(jax.image.resize(img, (b, nh, nw, 3), "linear", antialias=True), 0.0, 1.0)
    return img


def _plan(cfg: ModelConfig, scfg: SamplerConfig, params, images_u8, free, starts, goals, keys):
    b, h, w, _ = images_u8.shape
    if free is None:  # on the device: exact in integers, the mask the host would compute
        free = default_free_masks(cfg, images_u8, starts, goals)
    img = prepare_images(cfg, images_u8)
    # the network frame is resolution independent: n = 2 p / (size - 1) - 1 on either image
    s_net = pixels_to_net(cfg, starts, (h, w))
    g_net = pixels_to_net(cfg, goals, (h, w))
    costs = None
    if scfg.guidance.on:  # the cost map at the caller's resolution, from the scoring mask
        ref = max(cfg.layout.image_size)
        costs = jax.vmap(lambda f: obstacle_cost(f, scfg.guidance.sigmas, ref))(free)
    paths_net = sample(cfg, scfg, params, img, s_net, g_net, keys, costs)  # [B, S, T, 2]
    paths = net_to_pixels(cfg, paths_net, (h, w))
    scores = jax.vmap(score_paths, in_axes=(0, 0, 0, 0, None, None))(
        free, paths, starts, goals, 2.0, 3.0
    )
    best = jax.vmap(select_best)(scores["valid"], scores["length"], scores["free_fraction"])
    take = lambda a: jnp.take_along_axis(a, best.reshape((b,) + (1,) * (a.ndim - 1)), 1)[:, 0]
    return PlanResult(
        paths=take(paths),
        valid=take(scores["valid"]),
        length=take(scores["length"]),
        samples=paths,
        sample_valid=scores["valid"],
        sample_length=scores["length"],
        sample_free_fraction=scores["free_fraction"],
    )


def _on_device(x, dtype) -> jax.Array:
    """x as a device array of dtype; a NumPy array is cast on the host and put on the device
    (``jnp.asarray`` would compile a small program for every new shape)."""
    if isinstance(x, jax.Array):
        return x if x.dtype == dtype else x.astype(dtype)
    return jax.device_put(np.asarray(x, dtype))


def problem_keys(key, b: int) -> jax.Array:
    """[b] typed per-problem keys from ``key``: one typed key (split into b), [b] typed keys, or
    a legacy ``jax.random.PRNGKey`` ([2] uint32, split into b; [b, 2]: one per problem)."""
    key = jax.device_put(key) if isinstance(key, np.ndarray) else key
    if not hasattr(key, "dtype"):
        raise TypeError(f"key: expected a jax.random.key or PRNGKey, got {type(key).__name__}")
    if not jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        if key.dtype != jnp.uint32 or key.ndim not in (1, 2) or key.shape[-1] != 2:
            raise ValueError(
                "key: expected a typed key (jax.random.key), [B] typed keys, or a legacy "
                f"jax.random.PRNGKey ([2] or [B, 2] uint32), got {key.dtype}{list(key.shape)}"
            )
        key = jax.random.wrap_key_data(key)
    if key.ndim == 0:
        return jax.random.split(key, b)
    check_array("key", key, 1, (b,))
    return key


@dataclass
class Planner:
    cfg: ModelConfig
    params: dict = field(repr=False)  # a weight tree: too long to print
    source: str = "<memory>"
    horizon_buckets: tuple[int, ...] = ()  # training horizons, from the checkpoint's record
    # the noise schedule the network was trained with (the checkpoint's record, else the paper's)
    schedule: NoiseSchedule = NoiseSchedule()
    # the guidance ``plan`` uses when its call names none: the checkpoint's recommendation
    # (metadata.guidance, :func:`checkpoint_guidance`), else off (the paper's sampler)
    guidance: GuidanceConfig = GuidanceConfig()
    # a folder of compiled programs (dippest_jax.io.programs): a plan compiled once is loaded
    # from there by later processes instead of traced and compiled again (the command line sets
    # it; None: off)
    program_cache: str | None = None
    # the size (px a side) of the maps the network was trained on, from the checkpoint's
    # record; None: its input size (``cfg.layout.image_size``). Larger when the network reads
    # resized maps (``TrainConfig.net_size``).
    map_size: int | None = None
    # compiled plans by call settings; not an argument, so ``dataclasses.replace`` (another
    # network, other weights) starts an empty one instead of sharing this one's programs
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def at_size(self, image_size: int, propagate: int | None = None) -> Planner:
        """This planner's network (a map-reading one, ``cfg.local``) on ``image_size`` px
        images, its weights unchanged (:func:`dippest_jax.io.checkpoint.rescaled_config`), e.g.
        ``dipper_wave`` at 50 px, the size its weights were trained at, for fast local frames.
        ``propagate``: wavefront sweeps (None: this planner's scaled with the side, at least 1).
        Its guidance and schedule are kept (the guidance was picked at this planner's size)."""
        if self.cfg.local is None:
            raise ValueError(
                f"image_size: {self.source} is not a map-reading network; only those (with "
                "LocalConfig) run at another input size"
            )
        if propagate is None and self.cfg.local.propagate and isinstance(image_size, int):
            side = self.cfg.layout.image_size[0]
            propagate = max(1, round(self.cfg.local.propagate * image_size / side))
        cfg = checkpoint.rescaled_config(self.cfg, image_size, propagate)
        return dataclasses.replace(self, cfg=cfg)

    def plan(
        self,
        images,
        starts,
        goals,
        key: jax.Array,
        scheduler: str = "ddim",
        steps: int = 10,
        num_samples: int = 1,
        horizon: int | str | None = None,
        inpaint: bool = True,
        free_masks=None,
        mesh=None,
        guidance: float | GuidanceConfig | None = None,
        exec: ExecConfig | None = None,
    ) -> PlanResult:
        """images [B, H, W, 3] uint8 (any H, W >= 2); starts, goals [B, 2] pixel coordinates of
        those images (x = column, y = row); key: one PRNG key (split into B per-problem keys inside)
        or [B] per-problem keys (problem b's result depends only on its key), typed
        (``jax.random.key``) or legacy (``jax.random.PRNGKey``, see :func:`problem_keys`). horizon:
        None = :func:`default_horizon`, "max" = the largest training horizon, or an int (a multiple
        of 8). free_masks [B, H, W] bool: the occupancy to score paths on (default: luminance > 0.5
        of the image; for a network that reads the image relative to its floor, the floor-relative
        mask: ``validity.default_free_masks``). With num_samples > 1 the shortest valid sample is
        returned. inpaint (default True: better on held-out maps, see docs/eval_global.md) pins the
        endpoints while sampling. Returns a :class:`PlanResult` in the same pixel coordinates. mesh:
        a :func:`dippest_jax.parallel.env_mesh`; the batch (a multiple of its devices) is split over
        them and the weights replicated, with the same result as without (see
        :mod:`dippest_jax.parallel`). guidance: obstacle-cost guidance on the scoring mask
        (:mod:`dippest_jax.diffusion.guidance`; a float is its ``scale`` with the other settings
        of ``self.guidance``, 0 = off, the paper's sampler; None = ``self.guidance``, the
        checkpoint's recommendation). exec: how it is computed
        (:class:`dippest_jax.exec.ExecConfig`, "auto" by default; part of the compiled
        function's cache key)."""
        check_array("images", images, 4, (None, None, None, 3), kind="uint8")
        b, h, w, _ = images.shape
        if h < 2 or w < 2:
            raise ValueError(f"images: expected H, W >= 2, got {h}x{w}")
        for name, p in (("starts", starts), ("goals", goals)):
            check_array(name, p, 2, (b, 2), kind="float")
            p = np.asarray(p)
            if np.any(p < 0) or np.any(p[:, 0] > w - 1) or np.any(p[:, 1] > h - 1):
                raise ValueError(
                    f"{name}: every point must lie inside the {w}x{h} image (x in "
                    f"[0, {w - 1}], y in [0, {h - 1}])"
                )
        check_batch(("images", "starts", "goals"), images, starts, goals)
        if free_masks is not None:  # else computed inside the program (no host pass)
            check_array("free_masks", free_masks, 3, (b, h, w))
        if horizon is None:
            horizon = default_horizon(
                starts, goals, (h, w), self.cfg.layout.image_size, self.horizon_buckets
            )
        elif horizon == "max":
            horizon = max(self.horizon_buckets or (MAX_HORIZON,))
        if guidance is None:
            guidance = self.guidance
        elif isinstance(guidance, int | float) and not isinstance(guidance, bool):
            # a scale: the planner's other settings (e.g. a recorded route weight) kept
            guidance = as_guidance_config(dataclasses.replace(self.guidance, scale=float(guidance)))
        else:
            guidance = as_guidance_config(guidance)
        scfg = SamplerConfig(
            scheduler=scheduler,
            steps=steps,
            horizon=horizon,
            num_samples=num_samples,
            inpaint=inpaint,
            guidance=guidance,
            schedule=self.schedule,
            exec=check_exec(ExecConfig() if exec is None else exec),
        )
        check_sampler_config(self.cfg, scfg)
        if mesh is not None:
            from dippest_jax.parallel import check_divisible, shard_envs

            check_divisible(mesh, "images", b)
        keys = problem_keys(key, b)
        args = (
            self.params,
            _on_device(images, np.uint8),
            None if free_masks is None else _on_device(free_masks, bool),
            _on_device(starts, np.float32),
            _on_device(goals, np.float32),
            keys,
        )
        if self.program_cache is not None and mesh is None:
            from dippest_jax.io.programs import cached_program, shape_key

            ck = ("program", scfg, shape_key(args))
            fn = self._cache.get(ck)
            if fn is None:
                out_tree = jax.tree.structure(
                    PlanResult(*[0] * len(dataclasses.fields(PlanResult)))
                )
                body = partial(_plan, self.cfg, scfg)
                fn = cached_program(
                    self.program_cache, "plan", (self.cfg, scfg), body, args, out_tree
                )
                self._cache[ck] = fn
            return fn(*args)
        fn = self._cache.get((scfg, mesh))
        if fn is None:
            body = partial(_plan, self.cfg, scfg)
            if mesh is None:
                fn = jax.jit(body)
            else:
                fn = shard_envs(body, mesh, (False, True, True, True, True, True))
            self._cache[(scfg, mesh)] = fn
        return fn(*args)


def sweep_steps(planner: Planner, images, starts, goals, key, counts, **plan_kw) -> dict:
    """``planner.plan`` at each of ``counts`` denoising steps on the same problems and the same
    initial noise (the paths' first draw depends only on the key) -> {steps: PlanResult}. Each
    count compiles once (the planner's cache keeps it for the next sweep)."""
    counts = tuple(counts)
    if not counts or any(isinstance(c, bool) or not isinstance(c, int) or c < 1 for c in counts):
        raise ValueError(f"counts: expected positive ints, got {counts!r}")
    return {c: planner.plan(images, starts, goals, key, steps=c, **plan_kw) for c in counts}


def checkpoint_schedule(side: dict) -> NoiseSchedule:
    """The noise schedule a checkpoint's sidecar records: ``metadata.schedule`` (written by
    training), else the training config's step count, else the paper's schedule (converted
    torch checkpoints)."""
    meta = side.get("metadata", {})
    if "schedule" in meta:
        return NoiseSchedule.from_record(meta["schedule"])
    tc = meta.get("train_config", {})
    if "num_train_timesteps" in tc:
        return NoiseSchedule(num_train_timesteps=tc["num_train_timesteps"])
    return NoiseSchedule()


def checkpoint_guidance(side: dict) -> GuidanceConfig:
    """The guidance a checkpoint's sidecar recommends: ``metadata.guidance`` (the fields of a
    :class:`GuidanceConfig`, written by ``experiments/sweep_guidance.py --record``), else off."""
    rec = side.get("metadata", {}).get("guidance")
    if rec is None:
        return GuidanceConfig()
    names = {f.name for f in dataclasses.fields(GuidanceConfig)}
    if not isinstance(rec, dict) or set(rec) - names:
        raise ValueError(
            f"metadata.guidance: expected a dict of GuidanceConfig fields {sorted(names)}, "
            f"got {rec!r}"
        )
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in rec.items()}
    return as_guidance_config(GuidanceConfig(**kw))


def load_planner(
    path=None,
    schedule: NoiseSchedule | dict | None = None,
    program_cache=None,
    guidance: float | GuidanceConfig | None = None,
) -> Planner:
    """A :class:`Planner` from a checkpoint folder; None = ``$DIPPEST_CHECKPOINT`` or the
    shipped default checkpoint. It samples with the noise schedule the checkpoint records
    (:func:`checkpoint_schedule`); ``schedule`` overrides it: a :class:`NoiseSchedule`, or a
    dict of the fields to change. ``program_cache``: a folder in which compiled programs (and
    the network's parameter shapes) are kept between processes (:mod:`dippest_jax.io.programs`;
    ``Planner.program_cache``). ``guidance``: the planner's default guidance
    (``Planner.guidance``; a float is a scale); None = the checkpoint's recommendation
    (:func:`checkpoint_guidance`), off where it records none."""
    if path is None:
        path = os.environ.get(CHECKPOINT_ENV) or DEFAULT_CHECKPOINT
    cfg, params = checkpoint.load(path, cache_dir=program_cache)
    _, side = checkpoint.load_config(path)
    meta = side.get("metadata", {})
    sched = checkpoint_schedule(side)
    if isinstance(schedule, dict):
        sched = NoiseSchedule.from_record({**sched.to_record(), **schedule})
    elif schedule is not None:
        if not isinstance(schedule, NoiseSchedule):
            raise TypeError(f"schedule: expected a NoiseSchedule or a dict, got {schedule!r}")
        sched = schedule
    buckets = meta.get("schedule", {}).get("horizon_buckets") or meta.get("train_config", {}).get(
        "buckets", ()
    )
    guide = checkpoint_guidance(side) if guidance is None else as_guidance_config(guidance)
    pc = None if program_cache is None else str(program_cache)
    map_size = meta.get("train_config", {}).get("map_size")
    return Planner(
        cfg,
        params,
        str(path),
        tuple(buckets),
        sched,
        program_cache=pc,
        guidance=guide,
        map_size=None if map_size is None else int(map_size),
    )


def load_dippest_planners(checkpoint_path=None, global_checkpoint=None) -> tuple:
    """DiPPeST's two planners -> (local, global): ``local`` plans its frames, ``global`` (None:
    ``local`` does) its frame-0 global plan. With neither given (and no
    ``$DIPPEST_CHECKPOINT``): the local frames with ``DEFAULT_LOCAL_CHECKPOINT``
    (``dipper_wave_fast``) and the global plan with the default (``dipper_wave``). A given
    ``checkpoint_path`` (or ``$DIPPEST_CHECKPOINT``) plans both unless ``global_checkpoint``
    is given too."""
    glob = None if global_checkpoint is None else load_planner(global_checkpoint)
    if checkpoint_path is None and not os.environ.get(CHECKPOINT_ENV):
        return load_planner(DEFAULT_LOCAL_CHECKPOINT), glob or load_planner()
    return load_planner(checkpoint_path), glob
