"""Training DiPPeR: epsilon-prediction MSE, AdamW + warmup-cosine, EMA, orbax resume, data parallel.

Everything a step needs is derived from ``(TrainConfig, TrainState)``: the horizon bucket of
step s is drawn from ``numpy.random.default_rng([seed, s])`` and every random array from
``fold_in(state.key, s)``, so a run resumed from a checkpoint reproduces the uninterrupted run.

Data: problems from :func:`dippest_jax.training.data.make_problems` live on the device(s), split by
horizon bucket (the smallest bucket >= the path's point count; shorter paths are padded by
repeating the goal). A step gathers a batch from one bucket, applies a random label-exact
symmetry and (``colour=True``) colour augmentation, noises the path and regresses the noise.
The batch is sharded over a 1-D mesh of all local devices (axis ``data``); params are replicated.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from dippest_jax.diffusion.schedulers import NoiseSchedule, add_noise, make_ddpm
from dippest_jax.io import checkpoint
from dippest_jax.model import (
    LayoutConfig,
    ModelConfig,
    encode_problem,
    init_params,
    local_features,
    make_config,
    pixels_to_net,
    predict_noise_from_cond,
)
from dippest_jax.training.data import FAMILIES, augment, make_problems
from dippest_jax.training.data.colour import colourise
from dippest_jax.training.data.dataset import FIELD_NONE, FIELD_SCALE, MAX_POINTS


@dataclass(frozen=True)
class TrainConfig:
    model: dict = field(
        default_factory=lambda: dict(
            width=32, down_dims=(64, 128, 256), kernel_size=5, step_embed_dim=64
        )
    )
    steps: int = 8000
    batch_size: int = 256
    lr: float = 3e-4
    warmup_steps: int = 500
    weight_decay: float = 1e-4
    ema_decay: float = 0.999
    grad_clip: float = 1.0
    buckets: tuple[int, ...] = (64, 128, 192, 256)
    n_train: int = 60000
    n_val: int = 512
    data_seed: int = 0
    val_seed: int = 10**6  # held-out problems come from a disjoint seed
    seed: int = 0
    colour: bool = False
    # with colour: the share of each batch that is colourised, drawn per example; the rest
    # stays black and white (1.0: every image coloured; < 1: one model for both kinds of map)
    colour_fraction: float = 1.0
    compute_dtype: str = "float32"
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"  # the noise schedule (the paper's: squared cosine)
    log_every: int = 100
    ckpt_every: int = 1000
    # warm start: a model checkpoint folder whose (EMA) weights initialise params and EMA; the
    # optimiser, its schedule and the step count start afresh (a fine-tuning run)
    init_from: str | None = None
    # warm start of the image encoder: a checkpoint folder whose encoder and layout (but for
    # the image size) match this model's; its encoder weights initialise the encoder, and its
    # map-reading head's the local head where both have the same LocalConfig (the sweep count
    # aside); the U-Net starts from random weights (a new denoiser on a trained encoder, e.g.
    # a shallower U-Net). Exclusive with init_from.
    init_encoder_from: str | None = None
    # training paths keep this many px off obstacles where there is room (make_problems'
    # clearance; 0 = the plain shortest paths of the paper)
    clearance: float = 0.0
    # weight of the distance-field loss of models with LocalConfig.fields (cost / FIELD_NORM px)
    field_weight: float = 1.0
    # a call that resumes a run at step s draws its problems from data_seed + s (new problems
    # for every continuation) instead of data_seed
    fresh_data_on_resume: bool = False
    # held-out success (DDIM-10, 1 sample, inpainting) on n_val problems of val_seed, logged
    # every val_every steps and at the end (0 = never)
    val_every: int = 0
    # maps of map_size x map_size px (the network's input size too, unless net_size); other
    # than 100 only for scaled-down experiments: endpoint distances and path lengths scale with it
    map_size: int = 100
    # the network's input size when it is smaller than the maps (0: map_size): images are
    # resized to net_size x net_size as the planner resizes them, and the training paths are
    # thinned to every path_stride-th point so that they keep about one network pixel between
    # points; buckets count those points
    net_size: int = 0
    # the map families of the training problems, each problem's drawn uniformly from this
    # tuple: repeat a name to weight it (e.g. "maze" three times: a maze-heavy mix); the
    # validation problems keep the project's even mix
    families: tuple[str, ...] = FAMILIES

    def __post_init__(self):
        if not self.families or any(f not in FAMILIES for f in self.families):
            raise ValueError(
                f"families: expected a non-empty tuple of names from {FAMILIES}, "
                f"got {self.families!r}"
            )
        if not 0.0 <= self.colour_fraction <= 1.0:
            raise ValueError(
                f"colour_fraction: expected a share in [0, 1], got {self.colour_fraction!r}"
            )
        if self.net_size and not 16 <= self.net_size <= self.map_size:
            raise ValueError(
                f"net_size: expected 0 (the map size) or an int in [16, map_size={self.map_size}],"
                f" got {self.net_size!r}"
            )

    @property
    def net_px(self) -> int:
        """The network's input size (px a side)."""
        return self.net_size or self.map_size

    @property
    def path_stride(self) -> int:
        """Every path_stride-th training path point is kept (1 unless net_size < map_size)."""
        return max(1, (self.map_size - 1) // (self.net_px - 1))

    def model_config(self) -> ModelConfig:
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in self.model.items()}
        lay = dict(kw.pop("layout", None) or {})  # e.g. {"image_input": "floor"}
        if self.net_px != 100:
            lay["image_size"] = (self.net_px, self.net_px)
        if lay:
            names = {f.name for f in dataclasses.fields(LayoutConfig)}
            if set(lay) - names:
                raise ValueError(
                    f"model.layout: unknown LayoutConfig field(s) {sorted(set(lay) - names)}"
                )
            lay = {k: tuple(v) if isinstance(v, list) else v for k, v in lay.items()}
            kw["layout"] = LayoutConfig(**lay)
        return make_config(**kw, compute_dtype=self.compute_dtype)

    def problem_kw(self) -> dict:
        """make_problems' size arguments for this config's maps."""
        if self.map_size == 100:
            need = self.path_stride * (max(self.buckets) - 1) + 1
            return {} if need <= MAX_POINTS else {"max_points": need}
        f = self.map_size / 100
        return dict(
            size=self.map_size,
            min_dist=20.0 * f,
            max_len=int(round(250 * f)),
            max_points=self.path_stride * (max(self.buckets) - 1) + 1,
        )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        bad = set(d) - names
        if bad:
            raise ValueError(f"config: unknown TrainConfig field(s) {sorted(bad)}")
        d = {k: tuple(v) if k in ("buckets", "families") else v for k, v in d.items()}
        return cls(**d)

    def wants_fields(self) -> bool:
        loc = self.model_config().local
        return loc is not None and loc.fields and self.field_weight > 0


def tiny_train_config(**changes) -> TrainConfig:
    """CPU-sized: tiny network, a few hundred problems, a few steps."""
    base = TrainConfig(
        model=dict(
            width=16, blocks=(1, 1, 1, 1), down_dims=(16, 32), kernel_size=3, step_embed_dim=16
        ),
        steps=6,
        batch_size=8,
        warmup_steps=2,
        buckets=(64, 128, 256),
        n_train=64,
        n_val=16,
        log_every=2,
        ckpt_every=3,
    )
    return dataclasses.replace(base, **changes)


@flax.struct.dataclass
class TrainState:
    step: jax.Array
    params: dict
    ema_params: dict
    opt_state: optax.OptState
    key: jax.Array  # raw uint32 key data (orbax stores plain arrays)


def make_optimizer(tc: TrainConfig) -> optax.GradientTransformation:
    sched = optax.warmup_cosine_decay_schedule(
        0.0, tc.lr, tc.warmup_steps, max(tc.steps, tc.warmup_steps + 1), tc.lr * 0.05
    )
    return optax.chain(
        optax.clip_by_global_norm(tc.grad_clip), optax.adamw(sched, weight_decay=tc.weight_decay)
    )


def init_state(tc: TrainConfig) -> TrainState:
    cfg = tc.model_config()
    key = jax.random.key(tc.seed)
    if tc.init_from and tc.init_encoder_from:
        raise ValueError("init_from and init_encoder_from: give one warm start, not both")
    # a warm start's checkpoint is loaded and checked before any weights are initialised
    warm = _warm_start_encoder(tc, cfg) if tc.init_encoder_from else None
    if tc.init_from:
        params = _warm_start_params(tc, cfg)
    else:
        params = init_params(cfg, jax.random.fold_in(key, 0))
    if warm is not None:
        params = {**params, **warm}
    return TrainState(
        step=jnp.zeros((), jnp.int32),
        params=params,
        ema_params=jax.tree.map(jnp.copy, params),
        opt_state=make_optimizer(tc).init(params),
        key=jax.random.key_data(jax.random.fold_in(key, 1)),
    )


# layout fields a warm start may change (no weight depends on them)
WARM_START_FREE_LAYOUT = ("image_input", "image_size")


def _sweeps_aside(local):
    """A LocalConfig (or None) with its wavefront's sweep count set aside (no weight depends on
    it; only whether it propagates at all does)."""
    return None if local is None else dataclasses.replace(local, propagate=int(local.propagate > 0))


def _warm_start_params(tc: TrainConfig, cfg: ModelConfig) -> dict:
    src_cfg, params = checkpoint.load(tc.init_from)

    # the weights fit whatever the dtype, the image input, the image size and the wavefront's
    # sweep count: none of them changes a weight's shape (a black-and-white map is its own
    # floor-relative image, so an "rgb" network trained on such maps warm-starts a "floor" one;
    # the encoder is convolutional and average-pooled, so a network trained on 50 px images
    # warm-starts one on 100 px images, whose wavefront then needs more sweeps)
    def comparable(c: ModelConfig) -> dict:
        d = c.replace(compute_dtype="float32").to_dict()
        for k in WARM_START_FREE_LAYOUT:
            d["layout"].pop(k)
        if d.get("local"):
            d["local"] = dataclasses.asdict(_sweeps_aside(c.local))
        return d

    mine, theirs = comparable(cfg), comparable(src_cfg)
    if mine != theirs:
        raise ValueError(
            f"init_from: checkpoint {tc.init_from} has model config {theirs}, "
            f"but this TrainConfig's model is {mine}"
        )
    # an image size can change a shape (a flatten-pooled encoder's conditioning width)
    want = jax.tree.map(lambda a: tuple(a.shape), checkpoint.template(cfg))
    if jax.tree.map(np.shape, params) != want:
        raise ValueError(
            f"init_from: checkpoint {tc.init_from}'s weights do not have this model's shapes"
        )
    return params


def _warm_start_encoder(tc: TrainConfig, cfg: ModelConfig) -> dict:
    """{"encoder": ...} of ``tc.init_encoder_from``, and its map-reading head {"local": ...}
    where both networks have one of the same config (its wavefront's sweep count aside). The
    layout must match but for the image size (no weight depends on it; a shape that does is
    caught by the shape check)."""
    src_cfg, params = checkpoint.load(tc.init_encoder_from)
    drop = lambda lay: {k: v for k, v in dataclasses.asdict(lay).items() if k != "image_size"}
    pairs = (("encoder", cfg.encoder, src_cfg.encoder),
             ("layout", drop(cfg.layout), drop(src_cfg.layout)))  # fmt: skip
    for part, mine, theirs in pairs:
        if mine != theirs:
            raise ValueError(
                f"init_encoder_from: checkpoint {tc.init_encoder_from} has {part} {theirs}, "
                f"but this TrainConfig's model has {mine}"
            )
    out = {"encoder": params["encoder"]}
    if cfg.local is not None and _sweeps_aside(cfg.local) == _sweeps_aside(src_cfg.local):
        out["local"] = params["local"]
    want = checkpoint.template(cfg)
    for part, tree in out.items():
        if jax.tree.map(np.shape, tree) != jax.tree.map(lambda a: tuple(a.shape), want[part]):
            raise ValueError(
                f"init_encoder_from: checkpoint {tc.init_encoder_from}'s {part} weights do not "
                "have this model's shapes"
            )
    return out


def thin_paths(path: np.ndarray, n_points: np.ndarray, stride: int):
    """Every ``stride``-th point of each path, its last point (the goal) kept: path [N, P, 2]
    padded by repeating the goal, n_points [N] -> (path [N, ceil((P - 1) / stride) + 1, 2],
    n_points [N]).
    ``stride`` 1 returns them as they are."""
    if stride == 1:
        return path, n_points
    n = np.asarray(n_points, np.int64)
    width = -(-(path.shape[1] - 1) // stride) + 1
    idx = np.minimum(np.arange(width)[None] * stride, np.maximum(n, 1)[:, None] - 1)
    thinned = np.take_along_axis(path, idx[..., None], axis=1)
    return thinned, (-(-(n - 1) // stride) + 1).astype(np.int32)


def bucket_data(problems: dict, buckets, stride: int = 1) -> dict[int, dict[str, np.ndarray]]:
    """{T: the problems whose path fits in T points, path cropped to [N_T, T, 2]}. Buckets are
    nested (a short path is in every bucket it fits), so the network sees every amount of goal
    padding and any bucket >= the path's length is a safe horizon at inference. ``stride``: the
    paths are first thinned to every stride-th point (:func:`thin_paths`,
    ``TrainConfig.path_stride``)."""
    paths, n = thin_paths(problems["path"], problems["n_points"], stride)
    out = {}
    for t in buckets:
        sel = n <= t
        if sel.any():
            out[t] = {
                "free": problems["free"][sel],
                "start": problems["start"][sel],
                "goal": problems["goal"][sel],
                "path": paths[sel, :t],
            }
            if "dist_goal" in problems:
                out[t]["fields"] = np.stack(
                    [problems["dist_start"][sel], problems["dist_goal"][sel]], axis=-1
                )
    return out


def bucket_for_step(tc: TrainConfig, sizes: dict[int, int], step: int) -> int:
    """Buckets are drawn uniformly (each holds every problem that fits it)."""
    ts = sorted(sizes)
    return int(ts[np.random.default_rng([tc.seed, step]).integers(len(ts))])


def make_batch(tc: TrainConfig, data: dict, key):
    """Gather and augment a batch: -> (images [B, n, n, 3] in [0, 1] at the network's size n,
    start, goal [B, 2] and path [B, T, 2] in that image's pixels, fields [B, M, M, 2] uint16 or
    None: the stored distance fields (at the map size M) from the start and to the goal, under
    the same symmetry)."""
    k_idx, k_aug, k_col = jax.random.split(key, 3)
    n = data["free"].shape[0]
    idx = jax.random.randint(k_idx, (tc.batch_size,), 0, n)
    sym = jax.random.randint(k_aug, (tc.batch_size,), 0, 8)
    free, s, g, p = jax.vmap(augment)(
        data["free"][idx], data["start"][idx], data["goal"][idx], data["path"][idx], sym
    )
    fields = None
    if "fields" in data:  # the same symmetry (augment moves the map's first two axes)
        none = jnp.zeros((tc.batch_size, 2))
        fields = jax.vmap(augment)(data["fields"][idx], none, none, none[:, None], sym)[0]
    bw = jnp.repeat(free[..., None].astype(jnp.float32), 3, axis=-1)
    img = bw
    if tc.colour:
        img = jax.vmap(colourise)(free, jax.random.split(k_col, tc.batch_size))
        if tc.colour_fraction < 1.0:
            k_mix = jax.random.fold_in(k_col, 1)  # the batch's other keys stay as they were
            coloured = jax.random.bernoulli(k_mix, tc.colour_fraction, (tc.batch_size,))
            img = jnp.where(coloured[:, None, None, None], img, bw)
    if tc.net_px != tc.map_size:  # as the planner resizes (prepare_images), points scaled alike
        n, m = tc.net_px, tc.map_size
        img = jax.image.resize(img, (tc.batch_size, n, n, 3), "linear", antialias=True)
        img = jnp.clip(img, 0.0, 1.0)
        f = (n - 1) / (m - 1)
        s, g, p = s * f, g * f, p * f
    return img, s, g, p, fields


FIELD_NORM = 100.0  # px: the distance-field head predicts cost / FIELD_NORM


def field_loss(pred, stored) -> jax.Array:
    """pred [B, h, w, 2] (the head's output at the feature map's resolution), stored [B, H, W,
    2] uint16 fields -> mean squared error of cost / FIELD_NORM over the pixels whose cost is
    known (the head's output resized, bilinear, to H x W)."""
    b, h, w, _ = stored.shape
    up = jax.image.resize(pred, (b, h, w, 2), "linear")
    known = stored != FIELD_NONE
    target = stored.astype(jnp.float32) / (FIELD_SCALE * FIELD_NORM)
    err = jnp.where(known, (up - target) ** 2, 0.0)
    return jnp.sum(err) / jnp.maximum(jnp.sum(known), 1)


def field_loss_cells(pred, stored) -> jax.Array:
    """The field loss of propagated fields (``LocalConfig.propagate``): pred [B, h, w, 2] (cost /
    FIELD_NORM at the feature map's cells), stored [B, H, W, 2] uint16 with H, W multiples of
    h, w -> mean squared error over the cells that hold a known pixel, against the least known
    cost among the cell's pixels (a wavefront over cells passes a cell that any pixel passes;
    a cell of obstacle pixels only is left to the learned cost)."""
    b, h, w, _ = pred.shape
    hh, ww = stored.shape[1:3]
    if hh % h or ww % w:
        raise ValueError(
            f"fields: expected a map size that is a multiple of {h}x{w}, got {hh}x{ww}"
        )
    known = stored != FIELD_NONE
    cost = jnp.where(known, stored.astype(jnp.float32) / (FIELD_SCALE * FIELD_NORM), jnp.inf)
    cell = jnp.min(cost.reshape(b, h, hh // h, w, ww // w, 2), axis=(2, 4))
    ok = jnp.isfinite(cell)
    err = jnp.where(ok, (pred - jnp.where(ok, cell, 0.0)) ** 2, 0.0)
    return jnp.sum(err) / jnp.maximum(jnp.sum(ok), 1)


def loss_fn(cfg: ModelConfig, sched, params, img, s, g, path, fields, key, field_weight=0.0):
    """-> (total loss, (noise MSE, field loss)): epsilon-prediction MSE, plus ``field_weight``
    times :func:`field_loss` for models with a distance-field head when ``fields`` are given."""
    k_t, k_n = jax.random.split(key)
    b = path.shape[0]
    x0 = pixels_to_net(cfg, path)
    t = jax.random.randint(k_t, (b,), 0, sched.num_train_timesteps)
    noise = jax.random.normal(k_n, x0.shape)
    x_t = add_noise(sched, x0, noise, t)
    s_net, g_net = pixels_to_net(cfg, s), pixels_to_net(cfg, g)
    use_fields = fields is not None and field_weight > 0
    cond, local_map, pred = encode_problem(cfg, params, img, s_net, g_net, with_fields=True)
    local = None if local_map is None else local_features(cfg, local_map, x_t)
    eps = predict_noise_from_cond(cfg, params, x_t, t, cond, local)
    mse = jnp.mean((eps - noise) ** 2)
    f_loss = jnp.zeros(())
    if use_fields and pred is not None:
        prop = cfg.local is not None and cfg.local.propagate
        f_loss = field_loss_cells(pred, fields) if prop else field_loss(pred, fields)
    return mse + field_weight * f_loss, (mse, f_loss)


def make_train_step(tc: TrainConfig, mesh: Mesh):
    cfg = tc.model_config()
    sched = make_ddpm(tc.num_train_timesteps, tc.beta_schedule)
    opt = make_optimizer(tc)
    batch_sharding = NamedSharding(mesh, PartitionSpec("data"))

    @partial(jax.jit, donate_argnums=(0,))
    def train_step(state: TrainState, data: dict):
        key = jax.random.fold_in(jax.random.wrap_key_data(state.key), state.step)
        k_batch, k_loss = jax.random.split(key)
        batch = make_batch(tc, data, k_batch)
        batch = jax.lax.with_sharding_constraint(batch, batch_sharding)
        fw = tc.field_weight if tc.wants_fields() else 0.0
        lf = partial(loss_fn, cfg, sched, field_weight=fw)
        (_, (loss, f_loss)), grads = jax.value_and_grad(lf, has_aux=True)(
            state.params, *batch, k_loss
        )
        updates, opt_state = opt.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        d = tc.ema_decay
        ema = jax.tree.map(lambda e, p: d * e + (1 - d) * p, state.ema_params, params)
        new = state.replace(step=state.step + 1, params=params, ema_params=ema, opt_state=opt_state)
        gnorm = jnp.sqrt(sum(jnp.sum(g * g) for g in jax.tree.leaves(grads)))
        return new, {"loss": loss, "field_loss": f_loss, "grad_norm": gnorm}

    return train_step


_COMPILED: dict = {}  # (config, mesh, the arguments' shapes and shardings) -> compiled step
_COMPILED_MAX = 8


def _step_key(tc: TrainConfig, mesh: Mesh, state: TrainState, data: dict):
    leaves, tree = jax.tree.flatten((state, data))
    conf = json.dumps(tc.to_dict(), sort_keys=True)  # (its model field is a dict)
    return (conf, mesh, tree, tuple((x.shape, x.dtype, x.sharding) for x in leaves))


def _compiled_steps(tc: TrainConfig, mesh: Mesh, state: TrainState, buckets: dict) -> dict:
    """{horizon: ``make_train_step(tc, mesh)`` compiled for that bucket's data}, kept for later
    ``train`` calls in the same process (resuming a run compiles nothing again). The buckets'
    programs are traced one after another and compiled at once, in threads (XLA compiles
    outside Python's lock): on a GPU, compiling four buckets one by one took about two minutes
    of a ten-minute run."""
    keys = {t: _step_key(tc, mesh, state, d) for t, d in buckets.items()}
    todo = {t: d for t, d in buckets.items() if keys[t] not in _COMPILED}
    lowered = {t: make_train_step(tc, mesh).lower(state, d) for t, d in todo.items()}
    if lowered:
        with ThreadPoolExecutor(len(lowered)) as pool:
            done = dict(
                zip(lowered, pool.map(lambda low: low.compile(), lowered.values()), strict=True)
            )
        for t, c in done.items():
            while len(_COMPILED) >= _COMPILED_MAX:
                _COMPILED.pop(next(iter(_COMPILED)))
            _COMPILED[keys[t]] = c
    return {t: _COMPILED[keys[t]] for t in buckets}


def make_mesh() -> Mesh:
    return Mesh(np.asarray(jax.devices()), ("data",))


def _ckpt_dir(run_dir: Path, step: int) -> Path:
    return run_dir / "state" / f"step_{step:08d}"


def latest_state_step(run_dir: Path) -> int | None:
    d = Path(run_dir) / "state"
    steps = sorted(int(p.name.split("_")[1]) for p in d.glob("step_*")) if d.is_dir() else []
    return steps[-1] if steps else None


def save_state(run_dir: Path, state: TrainState) -> None:
    import orbax.checkpoint as ocp

    path = _ckpt_dir(run_dir, int(state.step)).resolve()
    with ocp.StandardCheckpointer() as ckptr:
        ckptr.save(path, state)
        ckptr.wait_until_finished()


def restore_state(run_dir: Path, step: int, template: TrainState) -> TrainState:
    import orbax.checkpoint as ocp

    path = _ckpt_dir(run_dir, step).resolve()
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), template)
    with ocp.StandardCheckpointer() as ckptr:
        return ckptr.restore(path, abstract)


COMPACT_META = "state.json"
COMPACT_MAX_BYTES = 15 * 2**20  # each file of a compact state stays under this


def save_compact_state(directory, state: TrainState, max_bytes: int = COMPACT_MAX_BYTES):
    """Write ``state`` as a few files of at most ``max_bytes`` each (``state.json`` and
    ``state_NNN.npz``), small enough to carry between machines: the EMA in float32, the params
    and the optimiser's float moments in bfloat16 (stored as their uint16 bits), counters as
    they are: 10 bytes a parameter. :func:`load_compact_state` restores it (params and moments
    rounded to bfloat16; the EMA, which becomes the model, exactly). Returns the files
    written."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    parts = {
        "step": state.step,
        "params": state.params,
        "ema_params": state.ema_params,
        "opt_state": state.opt_state,
        "key": state.key,
    }
    files, chunk, size, index = [], {}, 0, []

    def flush():
        nonlocal chunk, size
        if chunk:
            path = d / f"state_{len(files):03d}.npz"
            np.savez(path, **chunk)
            files.append(path)
        chunk, size = {}, 0

    for part in ("step", "params", "ema_params", "opt_state", "key"):
        for i, leaf in enumerate(jax.tree.leaves(parts[part])):
            a = np.asarray(jax.device_get(leaf))
            low = part in ("opt_state", "params")
            bf16 = low and a.dtype == np.float32 and a.ndim >= 1
            if bf16:
                a = np.asarray(jnp.asarray(a, jnp.bfloat16)).view(np.uint16)
            if size + a.nbytes > max_bytes:
                flush()
            name = f"{part}_{i}"
            chunk[name] = a
            size += a.nbytes
            index.append({"name": name, "file": len(files), "bf16": bool(bf16)})
    flush()
    meta = {"step": int(state.step), "leaves": index, "files": [f.name for f in files]}
    (d / COMPACT_META).write_text(json.dumps(meta) + "\n")
    return [d / COMPACT_META, *files]


def load_compact_state(directory, template: TrainState) -> TrainState:
    """Inverse of :func:`save_compact_state` into the structure of ``template`` (an
    :func:`init_state` of the same TrainConfig); a file or leaf that does not fit raises
    ``ValueError``."""
    d = Path(directory)
    meta_path = d / COMPACT_META
    if not meta_path.is_file():
        raise FileNotFoundError(f"state: no {COMPACT_META} in {d}")
    meta = json.loads(meta_path.read_text())
    data = {}
    for name in meta["files"]:
        if not (d / name).is_file():
            raise FileNotFoundError(f"state: {d / name} is missing")
        with np.load(d / name) as z:
            data.update({k: z[k] for k in z.files})
    info = {e["name"]: e for e in meta["leaves"]}
    out = {}
    for part in ("step", "params", "ema_params", "opt_state", "key"):
        leaves, tree = jax.tree.flatten(getattr(template, part))
        new = []
        for i, ref in enumerate(leaves):
            name = f"{part}_{i}"
            if name not in data:
                raise ValueError(f"state: {name} missing from {d} (another model or optimiser?)")
            a = data[name]
            if info[name]["bf16"]:
                a = np.asarray(jnp.asarray(a.view(jnp.bfloat16), jnp.float32))
            if a.shape != ref.shape:
                raise ValueError(f"state: {name} has shape {a.shape}, expected {ref.shape}")
            new.append(jnp.asarray(a, ref.dtype))
        out[part] = jax.tree.unflatten(tree, new)
    return TrainState(**out)


def validation_success(tc: TrainConfig, params, problems: dict, planner=None) -> dict:
    """Held-out summary (:func:`dippest_jax.training.evaluate.summarize`) of ``params`` with
    DDIM-10, 1 sample, endpoint inpainting and the planner's default horizon on ``problems``: the
    evaluation protocol of ``docs/eval_global.md``. ``planner``: a Planner of this model to
    reuse (its compiled sampler is kept between calls; its params are replaced)."""
    from dippest_jax.planning.planner import Planner
    from dippest_jax.training.evaluate import evaluate

    if planner is None:
        cfg = tc.model_config().replace(compute_dtype="float32")
        planner = Planner(cfg, params, "<training>", tuple(tc.buckets), _planner_schedule(tc))
    planner.params = params
    r = evaluate(planner, problems, scheduler="ddim", steps=10, num_samples=1, inpaint=True)
    return r["summary"]


def train(
    tc: TrainConfig,
    run_dir,
    problems: dict | None = None,
    progress: bool = True,
    max_wall_s: float | None = None,
    max_total_s: float | None = None,
    resume_from: str | None = None,
    state_out: str | None = None,
):
    """Train (resuming from ``run_dir/state`` if present, or from a compact state folder
    ``resume_from``, see :func:`save_compact_state`). Writes ``run_dir/train_config.json``,
    ``run_dir/loss.jsonl`` and, at the end, the EMA weights as a model checkpoint in
    ``run_dir/model`` (and, with ``state_out``, the compact state there). Each bucket's step is
    compiled before the loop; ``max_wall_s`` stops early (after a state checkpoint) once
    training (not compiling) has run that long; the schedule still spans ``tc.steps``, so a
    later call resumes the same run. ``max_total_s`` does the same once this call as a whole
    (data, compiling and training) has run that long, for callers with a hard time limit.
    Held-out success is logged every ``tc.val_every`` steps and at the end (``val_success``
    records in loss.jsonl). Returns the final state."""
    t_call = time.perf_counter()
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "train_config.json").write_text(json.dumps(tc.to_dict(), indent=2) + "\n")
    state = init_state(tc)
    last = latest_state_step(run_dir)
    if last is not None:
        state = restore_state(run_dir, last, state)
    elif resume_from:
        state = load_compact_state(resume_from, state)
    start_step = int(state.step)
    t0 = time.perf_counter()
    if problems is None:
        seed = tc.data_seed + (start_step if tc.fresh_data_on_resume else 0)
        problems = make_problems(
            seed,
            tc.n_train,
            progress=_bar("data") if progress else None,
            clearance=tc.clearance,
            fields=tc.wants_fields(),
            families=tc.families,
            **tc.problem_kw(),
        )
    val = None
    if tc.n_val and tc.val_every:
        val = make_problems(tc.val_seed, tc.n_val, **tc.problem_kw())
    t_data = time.perf_counter() - t0
    mesh = make_mesh()
    repl = NamedSharding(mesh, PartitionSpec())
    buckets = {
        t: jax.device_put({k: jnp.asarray(v) for k, v in d.items()}, repl)
        for t, d in bucket_data(problems, tc.buckets, tc.path_stride).items()
    }
    sizes = {t: int(d["free"].shape[0]) for t, d in buckets.items()}
    state = jax.device_put(state, repl)
    # compile every bucket's step ahead of time, so max_wall_s and the logged wall times count
    # training alone (a later call in this process with the same config reuses them)
    t0 = time.perf_counter()
    compiled = _compiled_steps(tc, mesh, state, buckets)
    t_compile = time.perf_counter() - t0
    log = (run_dir / "loss.jsonl").open("a")
    bar = _bar("train") if progress else None
    t_train = time.perf_counter()
    t_val = 0.0  # validation time, not counted as training
    losses, f_losses = [], []

    val_planner = None
    if val is not None:  # one planner: its compiled sampler serves every validation
        from dippest_jax.planning.planner import Planner

        cfg_val = tc.model_config().replace(compute_dtype="float32")
        val_planner = Planner(cfg_val, None, "<training>", tuple(tc.buckets), _planner_schedule(tc))

    def validate(step):
        nonlocal t_val
        t0 = time.perf_counter()
        summ = validation_success(tc, state.ema_params, val, val_planner)
        t_val += time.perf_counter() - t0
        rec = {
            "step": step,
            "val_success": summ["all"]["success"],
            "val_line_blocked": summ["line:blocked"]["success"],
            "val_length_ratio": summ["all"]["length_ratio"],
            "val_n": int(summ["all"]["n"]),
            "val_s": time.perf_counter() - t0,
        }
        log.write(json.dumps(rec) + "\n")
        log.flush()
        if bar:
            print(f"\nstep {step}: held-out success {rec['val_success']:.3f}", flush=True)
        return rec

    s = start_step
    for s in range(start_step, tc.steps):
        t = bucket_for_step(tc, sizes, s)
        state, m = compiled[t](state, buckets[t])
        losses.append(m["loss"])
        f_losses.append(m["field_loss"])
        if (s + 1) % tc.log_every == 0 or s + 1 == tc.steps:
            vals = [float(v) for v in jax.device_get(losses)]
            fv = [float(v) for v in jax.device_get(f_losses)]
            losses, f_losses = [], []
            rec = {
                "step": s + 1,
                "loss": float(np.mean(vals)),
                "grad_norm": float(m["grad_norm"]),
                "wall_s": time.perf_counter() - t_train - t_val,
            }
            if tc.wants_fields():
                rec["field_loss"] = float(np.mean(fv))
            log.write(json.dumps(rec) + "\n")
            log.flush()
            if bar:
                bar(s + 1 - start_step, tc.steps - start_step, f"loss {rec['loss']:.4f}")
        now = time.perf_counter()
        out_of_time = (max_wall_s is not None and now - t_train - t_val > max_wall_s) or (
            max_total_s is not None and now - t_call > max_total_s
        )
        periodic = tc.val_every and (s + 1) % tc.val_every == 0 and s + 1 < tc.steps
        if val is not None and periodic and not out_of_time:
            validate(s + 1)
        if (s + 1) % tc.ckpt_every == 0 or s + 1 == tc.steps or out_of_time:
            save_state(run_dir, state)
        if out_of_time:
            if bar:
                print(f"\nstopping at step {s + 1}: out of time", flush=True)
            break
    wall = time.perf_counter() - t_train - t_val
    final_val = validate(int(state.step)) if val is not None else None
    log.close()
    meta = {
        "train_config": tc.to_dict(),
        "steps": int(state.step),
        "train_wall_s": wall,
        "compile_s": t_compile,
        "data_wall_s": t_data,
        "devices": [d.device_kind for d in jax.devices()],
        "init_from_steps": _source_steps(tc.init_from),
        "init_encoder_from_steps": _source_steps(tc.init_encoder_from),
        "jax": jax.__version__,
        "val_success": None if final_val is None else final_val["val_success"],
        "schedule": schedule_record(tc),
    }
    checkpoint.save(
        run_dir / "model",
        tc.model_config().replace(compute_dtype="float32"),
        jax.device_get(state.ema_params),
        weights_dtype="float16",
        metadata=meta,
    )
    if state_out:
        save_compact_state(state_out, state)
    return state


def export_model(tc: TrainConfig, state_dir, out_dir, metadata: dict | None = None):
    """The EMA weights of a compact state (:func:`save_compact_state`) as a model checkpoint
    (float16) in ``out_dir``, its metadata recording the noise schedule."""
    state = load_compact_state(state_dir, init_state(tc))
    meta = {"train_config": tc.to_dict(), "steps": int(state.step), **(metadata or {})}
    meta["schedule"] = schedule_record(tc)
    return checkpoint.save(
        out_dir,
        tc.model_config().replace(compute_dtype="float32"),
        jax.device_get(state.ema_params),
        weights_dtype="float16",
        metadata=meta,
    )


def schedule_record(tc: TrainConfig) -> dict:
    """The noise schedule and horizons a model was trained with, as its checkpoint stores them
    (the planner samples with them)."""
    rec = NoiseSchedule(tc.num_train_timesteps, tc.beta_schedule).to_record()
    return {**rec, "horizon_buckets": list(tc.buckets)}


def _planner_schedule(tc: TrainConfig) -> NoiseSchedule:
    return NoiseSchedule.from_record(schedule_record(tc))


def _source_steps(path) -> int | None:
    """Total training steps behind a warm-start checkpoint (its own and its sources')."""
    if not path:
        return None
    _, side = checkpoint.load_config(path)
    meta = side.get("metadata", {})
    return int(meta.get("steps", 0)) + int(meta.get("init_from_steps") or 0)


def _bar(label: str):
    t0 = time.perf_counter()

    def show(done, total, extra=""):
        el = time.perf_counter() - t0
        eta = el / max(done, 1) * (total - done)
        frac = done / max(total, 1)
        bar = "#" * int(30 * frac)
        end = "\n" if done >= total else ""
        print(f"\r{label} [{bar:<30}] {done}/{total} {extra} eta {_hms(eta)}", end=end, flush=True)

    return show


def _hms(s: float) -> str:
    s = int(math.ceil(s))
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"
