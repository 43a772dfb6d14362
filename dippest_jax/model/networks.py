"""Flax networks of DiPPeR: a GroupNorm ResNet-18 image encoder and ConditionalUnet1D.

Layouts are channels-last (images NHWC, paths [B, T, C]); padding reproduces torch's
(``Conv2d(padding=p)``, ``MaxPool2d(3, 2, 1)``, ``ConvTranspose1d(k=4, s=2, p=1)``), so weights
converted from torch give the same numbers (see :mod:`dippest_jax.io.convert`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import flax.linen as nn
import jax
import jax.numpy as jnp

from dippest_jax.model.config import FIELD_FEATURES, EncoderConfig, LocalConfig, UNetConfig

GN_EPS = 1e-5  # torch.nn.GroupNorm default


def mish(x):
    return x * jnp.tanh(jax.nn.softplus(x))


def _gn(groups: int, dtype, name: str) -> nn.GroupNorm:
    """torch's GroupNorm (two-pass variance)."""
    return nn.GroupNorm(
        num_groups=groups, epsilon=GN_EPS, dtype=dtype, use_fast_variance=False, name=name
    )


class Conv2D(nn.Module):
    """2-D convolution over NHWC with ``nn.Conv``'s parameter (``kernel`` [KH, KW, C_in, C_out],
    no bias) and symmetric zero padding ``padding`` on both axes.

    ``impl`` changes how it is computed, not the result (up to float rounding): "xla" is one
    ``lax.conv_general_dilated`` (cuDNN on GPU, as ``nn.Conv``); "matmul" stacks the KH x KW
    shifted (strided) views along channels and does one GEMM, which at one small image avoids
    cuDNN's per-call cost (see :class:`Conv1D`)."""

    features: int
    kernel_size: int
    stride: int = 1
    padding: int = 0
    dtype: jnp.dtype = jnp.float32
    impl: str = "xla"

    @nn.compact
    def __call__(self, x):
        k, s, p = self.kernel_size, self.stride, self.padding
        c_in = x.shape[-1]
        w = self.param("kernel", nn.initializers.lecun_normal(), (k, k, c_in, self.features))
        x, w = x.astype(self.dtype), w.astype(self.dtype)
        if self.impl == "xla":
            return jax.lax.conv_general_dilated(
                x, w, (s, s), ((p, p), (p, p)), dimension_numbers=("NHWC", "HWIO", "NHWC")
            )
        if self.impl != "matmul":
            raise ValueError(f"conv_impl: expected one of {CONV_IMPLS}, got {self.impl!r}")
        xp = jnp.pad(x, ((0, 0), (p, p), (p, p), (0, 0))) if p else x
        ho = (x.shape[1] + 2 * p - k) // s + 1
        wo = (x.shape[2] + 2 * p - k) // s + 1
        taps = [
            xp[:, i : i + s * (ho - 1) + 1 : s, j : j + s * (wo - 1) + 1 : s]
            for i in range(k)
            for j in range(k)
        ]
        cols = jnp.concatenate(taps, axis=-1) if len(taps) > 1 else taps[0]
        # materialised before the GEMM: XLA 0.11's GPU GEMM fusion, fusing these (strided)
        # slices into the dot's operand, fails a check in its tiling propagation (H100, S10)
        cols = jax.lax.optimization_barrier(cols)
        return cols @ w.reshape(k * k * c_in, self.features)


class BasicBlock(nn.Module):
    features: int
    stride: int
    group_size: int
    dtype: jnp.dtype = jnp.float32
    conv_impl: str = "xla"

    @nn.compact
    def __call__(self, x):
        g = self.features // self.group_size
        conv = lambda name, k, st, p: Conv2D(
            self.features, k, st, p, self.dtype, self.conv_impl, name=name
        )
        gn = lambda name: _gn(g, self.dtype, name)
        y = nn.relu(gn("bn1")(conv("conv1", 3, self.stride, 1)(x)))
        y = gn("bn2")(conv("conv2", 3, 1, 1)(y))
        if self.stride != 1 or x.shape[-1] != self.features:
            x = gn("downsample_bn")(conv("downsample_conv", 1, self.stride, 0)(x))
        return nn.relu(x + y)


class ResNetEncoder(nn.Module):
    """image [B, H, W, 3] float in [0, 1] -> feature [B, cfg.out_dim] (``EncoderConfig.pool``).

    ``conv_impl``: how its convolutions are computed (see :class:`Conv2D`), the same parameters
    and, up to float rounding, result."""

    cfg: EncoderConfig
    dtype: jnp.dtype = jnp.float32
    conv_impl: str = "xla"
    return_maps: bool = False  # also return the stem's and every stage's feature map

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        x = x.astype(self.dtype)
        x = Conv2D(c.width, 7, 2, 3, self.dtype, self.conv_impl, name="conv1")(x)
        x = nn.relu(_gn(c.width // c.group_size, self.dtype, "bn1")(x))
        maps = [x]  # stride 2
        x = nn.max_pool(x, (3, 3), (2, 2), padding=((1, 1), (1, 1)))
        for i, n in enumerate(c.blocks):
            for j in range(n):
                stride = 2 if (i > 0 and j == 0) else 1
                x = BasicBlock(
                    c.width * 2**i,
                    stride,
                    c.group_size,
                    self.dtype,
                    self.conv_impl,
                    name=f"layer{i + 1}_{j}",
                )(x)
            maps.append(x)  # strides 4, 8, 16, 32
        x = x.astype(jnp.float32)
        if c.pool == "flatten":
            pooled = nn.Dense(c.out_dim, name="pool_proj")(x.reshape(x.shape[0], -1))
        else:
            pooled = jnp.mean(x, axis=(1, 2))
        return (pooled, maps) if self.return_maps else pooled


FIELD_BIG = 1e3  # the wavefront's distance of a cell it has not reached
FIELD_CLIP = 4.0  # the propagated fields are clipped here before the waypoints read them
STEM_WIDTH = 16  # channels of the full-resolution image convolutions of a stride-1 LocalHead


WAVE_OFFSETS = tuple((dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx)


def _shift(a, dy: int, dx: int, fill: float):
    """a [..., h, w] -> a[..., y + dy, x + dx] at every (y, x), ``fill`` off the map."""
    h, w = a.shape[-2:]
    pad = ((0, 0),) * (a.ndim - 2) + ((1, 1), (1, 1))
    return jnp.pad(a, pad, constant_values=fill)[..., 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]


def _wave_steps(cost) -> jax.Array:
    """cost [B, h, w] or [B, h, w, 8] -> [B, 8, h, w]: the cost of the step into each cell
    from its neighbour WAVE_OFFSETS[k] (see :func:`wavefront`). The wavefront works with the
    map's two axes last (rows of w cells side by side in memory), which keeps its sweeps
    vectorised on a CPU."""
    lens = jnp.array([math.hypot(dy, dx) for dy, dx in WAVE_OFFSETS], jnp.float32)
    cost = cost.astype(jnp.float32)
    if cost.ndim == 3:
        both = jnp.stack([_shift(cost, dy, dx, FIELD_BIG) for dy, dx in WAVE_OFFSETS], 1)
        return 0.5 * (cost[:, None] + both) * lens[None, :, None, None]
    return jnp.moveaxis(cost, 3, 1) * lens[None, :, None, None]


def _relax(d, steps, with_best: bool = False):
    """d [B, S, h, w], steps [B, 8, h, w] -> min(d, every cell's distance through each of its
    neighbours) [B, S, h, w]; with ``with_best`` also the first neighbour k that attains the
    least of them (as argmin), [B, S, h, w] int32."""
    h, w = d.shape[-2:]
    pad = jnp.pad(d, ((0, 0), (0, 0), (1, 1), (1, 1)), constant_values=FIELD_BIG)
    m, best = None, None
    for k, (dy, dx) in enumerate(WAVE_OFFSETS):
        c = pad[:, :, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] + steps[:, k, None]
        if m is None:
            m, best = c, jnp.zeros(c.shape, jnp.int32)
        else:
            if with_best:
                best = jnp.where(c < m, k, best)
            m = jnp.minimum(m, c)
    return (m, best) if with_best else jnp.minimum(d, m)


def _sweep(d, steps, n: int):
    """``n`` sweeps of :func:`_relax`, unrolled."""
    for _ in range(n):
        d = _relax(d, steps)
    return d


def _wave_forward(steps, seeds, sweeps: int, check: int = 0, impl: str = "xla"):
    """steps [B, 8, h, w], seeds [B, S, 2] -> (d, d0), each [B, S, h, w]: the fields after
    ``sweeps`` sweeps, and where they started (0 at the seeds, FIELD_BIG elsewhere).

    ``check`` > 0: the sweeps run ``check`` at a time (unrolled) in a while loop that stops
    after the first group that changed no cell. A sweep only lowers distances, so a group
    that changed nothing reached the fixed point, where every later sweep changes nothing
    either: the fields are the ``sweeps``-sweep fields exactly, bit for bit, in fewer sweeps
    (about a route's length in cells) and fewer loop trips (each a device round trip on a
    GPU). ``check`` 0: one sweep an iteration of a ``lax.scan``, all ``sweeps`` of them.
    ``impl`` "pallas": every map's sweeps in one program of one kernel, each map stopping at its
    own fixed point (:mod:`dippest_jax.model.wave_pallas`; the same fields, ``check`` unused)."""
    h, w = steps.shape[-2:]
    yy = jnp.arange(h)[None, None, :, None]
    xx = jnp.arange(w)[None, None, None, :]
    at = (yy == seeds[:, :, 1, None, None]) & (xx == seeds[:, :, 0, None, None])
    d0 = jnp.where(at, 0.0, FIELD_BIG).astype(jnp.float32)
    if impl == "pallas":
        from dippest_jax.model.wave_pallas import wave_sweeps

        return jnp.minimum(wave_sweeps(steps, seeds, sweeps, FIELD_BIG), FIELD_BIG), d0
    if impl != "xla":
        raise ValueError(f"impl: expected 'xla' or 'pallas', got {impl!r}")
    if check <= 0:
        d, _ = jax.lax.scan(lambda d, _: (_relax(d, steps), None), d0, None, length=sweeps)
        return jnp.minimum(d, FIELD_BIG), d0
    groups, rest = divmod(sweeps, check)

    def cond(state):
        i, _, changed = state
        return (i < groups) & changed

    def body(state):
        i, d, _ = state
        new = _sweep(d, steps, check)
        return i + 1, new, jnp.any(new < d)

    _, d, changed = jax.lax.while_loop(cond, body, (jnp.int32(0), d0, jnp.bool_(True)))
    if rest:  # the sweeps a whole group would overrun, only while the fields still change
        d = jax.lax.cond(changed, lambda d: _sweep(d, steps, rest), lambda d: d, d)
    return jnp.minimum(d, FIELD_BIG), d0


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4))
def _wave(steps, seeds, sweeps: int, check: int = 0, impl: str = "xla"):
    return _wave_forward(steps, seeds, sweeps, check, impl)[0]


def _wave_fwd(steps, seeds, sweeps, check, impl):
    d, d0 = _wave_forward(steps, seeds, sweeps, check, impl)
    return d, (steps, seeds, d, d0)


def _wave_bwd(sweeps, check, impl, res, g):
    """The exact gradient without the sweeps' intermediates: a converged cell's distance is its
    parent's plus the step between them, so a step's cost receives the upstream gradient of
    every cell below it in the least-cost tree (the subtree sums, gathered by ``sweeps`` sweeps
    back up the tree: a tree of ``sweeps`` sweeps is at most that deep)."""
    steps, seeds, d, d0 = res
    _, best = _relax(d, steps, with_best=True)
    # every reached cell but a seed has a parent (d0: 0 at the seeds, FIELD_BIG elsewhere)
    has = d < d0
    pick = [(best == k) & has for k in range(len(WAVE_OFFSETS))]  # each [B, S, h, w]

    def gather(acc, _):
        # cell x collects the sums of its children y = x - offset_k whose parent is x
        moved = [
            _shift(jnp.where(pick[k], acc, 0.0), -dy, -dx, 0.0)
            for k, (dy, dx) in enumerate(WAVE_OFFSETS)
        ]
        return g + sum(moved), None

    acc, _ = jax.lax.scan(gather, g, None, length=sweeps)
    d_steps = jnp.stack([jnp.sum(jnp.where(p, acc, 0.0), axis=1) for p in pick], axis=1)
    return d_steps, None


_wave.defvjp(_wave_fwd, _wave_bwd)


def wavefront(cost, seeds, sweeps: int, check: int = 0, impl: str = "xla") -> jax.Array:
    """cost [B, h, w] or [B, h, w, 8] > 0, seeds [B, S, 2] int cells (x = column, y = row) ->
    [B, h, w, S]: for each seed the least cost of an 8-connected path from it to every cell.
    With cost [B, h, w] a step costs the mean of its two cells' costs times its length (1, or
    sqrt(2) diagonally); with [B, h, w, 8] the step into a cell from its neighbour
    ``WAVE_OFFSETS[k]`` (dy, dx) costs ``cost[..., k]`` times its length, so a thin wall
    between two cells can be costly to cross while both cells stay cheap to reach.
    ``sweeps`` Bellman-Ford sweeps (each relaxes every cell from its 8 neighbours at once):
    exact for every cell whose least-cost path has at most ``sweeps`` steps; cells not reached
    stay at ``FIELD_BIG``. Differentiable in ``cost``, with a gradient that keeps nothing of the
    sweeps (``_wave_bwd``). ``check`` > 0 stops early once the fields stop changing, checked
    every ``check`` sweeps, with the same result (an execution choice: ``ExecConfig.wave_check``;
    :func:`_wave_forward`); ``impl`` "pallas" runs the sweeps in one Pallas kernel, a program a
    map (``ExecConfig.wave_impl``; the same fields)."""
    d = _wave(_wave_steps(cost), seeds.astype(jnp.int32), sweeps, check, impl)
    return jnp.moveaxis(d, 1, 3)


def field_features(d) -> jax.Array:
    """d [B, h, w, S] distance fields -> [B, h, w, 3 S]: the fields clipped to FIELD_CLIP, then
    each field's unit gradient (x, y) by central differences."""
    dc = jnp.minimum(d, FIELD_CLIP)
    gy, gx = jnp.gradient(dc, axis=(1, 2))
    n = jnp.sqrt(gx * gx + gy * gy + 1e-6)
    s = d.shape[-1]
    grads = jnp.stack([gx / n, gy / n], axis=-1).reshape(d.shape[:3] + (2 * s,))
    return jnp.concatenate([dc, grads], axis=-1)


def trace_route(d_goal, cost, seeds) -> jax.Array:
    """d_goal [h, w] (the :func:`wavefront` field to the goal), its step costs cost [h, w, 8]
    and seeds [2, 2] (the start's and the goal's cells, int x, y) -> cells [h w, 2] int32
    (x, y): the least-cost route from the start's cell, each cell followed by the neighbour
    through which its d_goal was reached, ending at the goal's cell and repeating it from
    there. Every cell's successor is found at once and the chain is followed by doubling (the
    2^j-th successor of every cell from the 2^(j-1)-th), so tracing ``h w`` cells takes about
    log2(h w) gathers rather than ``h w`` sequential steps. Cells the wavefront did not reach
    keep a successor among their equally unreached neighbours: a route from such a start is
    not a route."""
    h, w = d_goal.shape
    offs = jnp.array(WAVE_OFFSETS, jnp.int32)  # (dy, dx)
    lens = jnp.sqrt(jnp.sum(offs.astype(jnp.float32) ** 2, -1))
    pad = jnp.pad(d_goal.astype(jnp.float32), 1, constant_values=2 * FIELD_BIG)
    yy, xx = jnp.meshgrid(jnp.arange(h), jnp.arange(w), indexing="ij")
    through = (
        jnp.stack([pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy, dx in WAVE_OFFSETS], -1)
        + cost.astype(jnp.float32) * lens
    )
    k = jnp.argmin(through, axis=-1)
    ny = jnp.clip(yy + offs[k, 0], 0, h - 1)
    nx = jnp.clip(xx + offs[k, 1], 0, w - 1)
    goal = seeds[1, 1] * w + seeds[1, 0]
    succ = (ny * w + nx).reshape(-1).at[goal].set(goal)
    n = h * w
    steps = jnp.arange(1, n + 1)
    pos = jnp.full((n,), seeds[0, 1] * w + seeds[0, 0])
    for j in range(max(1, (n + 1).bit_length())):
        pos = jnp.where((steps >> j) & 1 == 1, succ[pos], pos)
        succ = succ[succ]
    return jnp.stack([pos % w, pos // w], -1).astype(jnp.int32)


def with_fields(y, d):
    """y [B, h, w, C], d [B, h, w, 2] -> y with its last ``FIELD_FEATURES`` channels replaced
    by :func:`field_features` of d."""
    return jnp.concatenate([y[..., : y.shape[-1] - FIELD_FEATURES], field_features(d)], -1)


def first_map(c: LocalConfig) -> int:
    """The index of the finest encoder map (strides 2, 4, ...) a LocalHead fuses down to: the
    map at ``c.stride``, or the stride-2 map for stride 1 (resized up)."""
    return {1: 0, 2: 0, 4: 1}[c.stride]


class LocalHead(nn.Module):
    """The encoder's feature maps (stride 2, 4, ... 32) -> one local feature map [B, h, w, C]
    at ``cfg.stride`` (:class:`~dippest_jax.model.config.LocalConfig`), fused top-down as in a
    feature pyramid: each map projected to C channels by a 1x1 convolution, the coarser sum
    resized (bilinear) to the finer map and added, then a 3x3 convolution, GroupNorm and ReLU.
    With ``cfg.fields`` also returns the distance-field head's output [B, h, w, 2]
    (else None). With ``cfg.propagate``, ``seeds`` [B, 2, 2] (the start's and the goal's cells
    of the feature map, int x, y) seed the :func:`wavefront` of a learned cost; its two fields
    are the fields output, and their :func:`field_features` replace the feature map's last
    ``FIELD_FEATURES`` channels. At ``cfg.stride`` 1 (which needs ``propagate``) the stride-2
    map is resized (bilinear) to the input's full resolution and the cost reads it beside two
    3x3 convolutions (``STEM_WIDTH`` channels) of ``image``, the encoder's input [B, H, W, C]:
    a wavefront over every input pixel, fine enough for corridors a few pixels wide."""

    cfg: LocalConfig
    group_size: int
    dtype: jnp.dtype = jnp.float32
    conv_impl: str = "xla"
    # with ``cfg.propagate``: also return the learned step costs [B, h, w, 8] the wavefront
    # read (what the sampler's per-sample routes perturb); ignored without it
    with_cost: bool = False
    # the wavefront's early stop and its sweeps' implementation (:func:`wavefront`'s ``check``
    # and ``impl``; the same fields for any value)
    wave_check: int = 0
    wave_impl: str = "xla"

    @nn.compact
    def __call__(self, maps, seeds=None, image=None):
        c = self.cfg
        first = first_map(c)
        conv = lambda f, k, name: Conv2D(f, k, 1, k // 2, self.dtype, self.conv_impl, name=name)
        top = None
        for i in reversed(range(first, len(maps))):
            m = maps[i].astype(self.dtype)
            lat = conv(c.channels, 1, f"lateral{i}")(m)
            if top is not None:
                b, h, w, _ = lat.shape
                top = jax.image.resize(top, (b, h, w, c.channels), "linear").astype(self.dtype)
                lat = lat + top
            top = lat
        y = conv(c.channels, 3, "smooth")(top)
        y = nn.relu(_gn(c.channels // self.group_size, self.dtype, "smooth_norm")(y))
        y = y.astype(jnp.float32)
        cost_in = y
        if c.stride == 1:
            if image is None:
                raise ValueError("image: a LocalHead at stride 1 needs the encoder's input")
            b, h, w, _ = image.shape
            y = jax.image.resize(y, (b, h, w, c.channels), "linear")
            groups = max(1, STEM_WIDTH // self.group_size)
            s = image.astype(self.dtype)
            for i in range(2):
                s = conv(STEM_WIDTH, 3, f"stem{i}")(s)
                s = nn.relu(_gn(groups, self.dtype, f"stem{i}_norm")(s))
            cost_in = jnp.concatenate([y, s.astype(jnp.float32)], -1)
        if c.propagate:
            if seeds is None:
                raise ValueError("seeds: a LocalHead with propagate needs the endpoints' cells")
            # the cost of entering each cell from each of its 8 neighbours; softplus(-3) ~
            # 0.05 at the start, about a cell's cost in FIELD_NORM units
            head = nn.Dense(8, bias_init=nn.initializers.constant(-3.0), name="cost")
            cost = nn.softplus(head(cost_in)) + 1e-3
            d = wavefront(cost, seeds, c.propagate, self.wave_check, self.wave_impl)
            out = (with_fields(y, d), (d if c.fields else None))
            return out + (cost,) if self.with_cost else out
        fields = nn.Dense(2, name="fields")(y) if c.fields else None
        return y, fields


def sinusoidal_embedding(k, dim: int):
    """k [B] -> [B, dim]: Diffusion Policy's SinusoidalPosEmb (sin half, then cos half)."""
    half = dim // 2
    freqs = jnp.exp(jnp.arange(half, dtype=jnp.float32) * -(math.log(10000.0) / (half - 1)))
    ang = k.astype(jnp.float32)[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.sin(ang), jnp.cos(ang)], axis=-1)


CONV_IMPLS = ("xla", "matmul")


class Conv1D(nn.Module):
    """1-D convolution over [B, L, C] with ``nn.Conv``'s parameters (``kernel`` [K, C_in, C_out],
    ``bias``) and symmetric zero padding.

    ``impl`` only changes how it is computed, not the result (up to float rounding): "xla" is
    one ``lax.conv_general_dilated`` (cuDNN on GPU); "matmul" stacks the K shifted views and
    does one [B * L_out, K * C_in] x [K * C_in, C_out] product, which XLA fuses with its
    neighbours and which avoids the layout transposes around cuDNN calls at small batch.
    """

    features: int
    kernel_size: int
    stride: int = 1
    padding: int = 0
    dtype: jnp.dtype = jnp.float32
    impl: str = "xla"

    @nn.compact
    def __call__(self, x):
        k, s, p = self.kernel_size, self.stride, self.padding
        c_in = x.shape[-1]
        w = self.param("kernel", nn.initializers.lecun_normal(), (k, c_in, self.features))
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        x, w = x.astype(self.dtype), w.astype(self.dtype)
        if self.impl == "xla":
            y = jax.lax.conv_general_dilated(
                x, w, (s,), ((p, p),), dimension_numbers=("NWC", "WIO", "NWC")
            )
        elif self.impl == "matmul":
            xp = jnp.pad(x, ((0, 0), (p, p), (0, 0)))
            n_out = (x.shape[1] + 2 * p - k) // s + 1
            taps = [xp[:, j : j + s * (n_out - 1) + 1 : s] for j in range(k)]
            cols = jnp.concatenate(taps, axis=-1) if k > 1 else taps[0]
            y = cols @ w.reshape(k * c_in, self.features)
        else:
            raise ValueError(f"conv_impl: expected one of {CONV_IMPLS}, got {self.impl!r}")
        return y + b.astype(self.dtype)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish."""

    features: int
    kernel_size: int
    n_groups: int
    dtype: jnp.dtype = jnp.float32
    conv_impl: str = "xla"

    @nn.compact
    def __call__(self, x):
        p = self.kernel_size // 2
        x = Conv1D(self.features, self.kernel_size, 1, p, self.dtype, self.conv_impl, name="conv")(
            x
        )
        return mish(_gn(self.n_groups, self.dtype, "norm")(x))


class CondResBlock1D(nn.Module):
    """Two Conv1dBlocks with FiLM of ``cond`` between them and a 1x1 residual projection.

    ``film`` [B, n] (optional) is this block's precomputed ``Dense(mish(cond))``: the sampler
    computes it for every denoising step before its loop (see ``model.film_table``).
    """

    features: int
    kernel_size: int
    n_groups: int
    predict_scale: bool
    dtype: jnp.dtype = jnp.float32
    conv_impl: str = "xla"

    @nn.compact
    def __call__(self, x, cond, film=None, film_only: bool = False):
        n = self.features * (2 if self.predict_scale else 1)
        if film is None:
            film = nn.Dense(n, dtype=self.dtype, name="cond")(mish(cond))
        if film_only:  # just this block's FiLM vector (x unused)
            return film
        blk = lambda name: Conv1dBlock(
            self.features,
            self.kernel_size,
            self.n_groups,
            self.dtype,
            self.conv_impl,
            name=name,
        )
        out = blk("block0")(x)
        emb = film.astype(self.dtype)[:, None, :]
        if self.predict_scale:
            out = emb[..., : self.features] * out + emb[..., self.features :]
        else:
            out = out + emb
        out = blk("block1")(out)
        if x.shape[-1] != self.features:
            x = Conv1D(self.features, 1, dtype=self.dtype, impl="matmul", name="residual")(x)
        return out + x


class ConvTranspose1d(nn.Module):
    """torch ``ConvTranspose1d(C, C, 4, stride=2, padding=1)``: [B, L, C] -> [B, 2L, C].

    ``kernel`` is stored as [K, C_in, C_out] in the torch tap order (not flipped).
    """

    features: int
    kernel_size: int = 4
    stride: int = 2
    padding: int = 1
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        k = self.kernel_size
        w = self.param(
            "kernel", nn.initializers.lecun_normal(), (k, x.shape[-1], self.features), jnp.float32
        )
        b = self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32)
        x, w = x.astype(self.dtype), w.astype(self.dtype)
        pad = k - 1 - self.padding
        y = jax.lax.conv_general_dilated(
            x,
            w[::-1],
            window_strides=(1,),
            padding=((pad, pad),),
            lhs_dilation=(self.stride,),
            dimension_numbers=("NWC", "WIO", "NWC"),
        )
        return y + b.astype(self.dtype)


@dataclass(frozen=True)
class UNetOp:
    """One operation of the U-Net's block plan (:func:`unet_plan`), on the running activation h:
    "res": a conditional residual block named ``name`` with ``features`` outputs ("res_skip":
    the same on h concatenated with the skip popped last); "skip": push h; "down" / "up": the
    stride-2 convolution / transposed convolution ``name``; "final": the last Conv1dBlock."""

    kind: str
    name: str = ""
    features: int = 0


def unet_plan(cfg: UNetConfig) -> tuple[UNetOp, ...]:
    """ConditionalUnet1D's topology as one list of operations, the single description that the
    Flax module (:class:`ConditionalUnet1D`) and the fused Pallas step
    (:func:`dippest_jax.model.fused.unet_eps`) both walk. Diffusion Policy's up path has one
    level fewer than the down path, so the first skip is never used. The final 1x1 convolution
    to ``input_dim`` follows the plan."""
    d, n = cfg.down_dims, len(cfg.down_dims)
    ops = []
    for i, f in enumerate(d):
        ops += [UNetOp("res", f"down{i}_res0", f), UNetOp("res", f"down{i}_res1", f)]
        ops.append(UNetOp("skip"))
        if i < n - 1:
            ops.append(UNetOp("down", f"down{i}_downsample", f))
    ops += [UNetOp("res", f"mid{j}", d[-1]) for j in range(2)]
    for i, f in enumerate(reversed(d[:-1])):
        ops += [UNetOp("res_skip", f"up{i}_res0", f), UNetOp("res", f"up{i}_res1", f)]
        ops.append(UNetOp("up", f"up{i}_upsample", f))
    ops.append(UNetOp("final", "final_block", d[0]))
    return tuple(ops)


def unet_blocks(cfg: UNetConfig) -> list[tuple[str, int]]:
    """(name, features) of the conditional residual blocks of the plan, in call order."""
    return [(op.name, op.features) for op in unet_plan(cfg) if op.kind in ("res", "res_skip")]


class ConditionalUnet1D(nn.Module):
    """x_t [B, T, input_dim], k [B] int, global_cond [B, D] -> eps [B, T, input_dim].

    With ``film`` (a dict block name -> [B, n], from ``model.film_table``) the step embedding and
    the blocks' FiLM layers are not evaluated: ``k`` and ``global_cond`` are then ignored. With
    ``film_only=True`` it returns that dict for ``k`` and ``global_cond`` instead (x unused).
    The topology is :func:`unet_plan`'s.
    """

    cfg: UNetConfig
    dtype: jnp.dtype = jnp.float32
    conv_impl: str = "xla"

    @nn.compact
    def __call__(self, x, k, global_cond, film=None, film_only: bool = False):
        c = self.cfg
        if film is None:
            d = c.step_embed_dim
            emb = sinusoidal_embedding(k, d)
            emb = nn.Dense(4 * d, dtype=self.dtype, name="step_fc1")(emb)
            emb = nn.Dense(d, dtype=self.dtype, name="step_fc2")(mish(emb))
            cond = jnp.concatenate([emb, global_cond.astype(emb.dtype)], axis=-1)
            film = {}
        else:
            cond = None

        def block(f, name, x, film_only=False):
            mod = CondResBlock1D(
                f,
                c.kernel_size,
                c.n_groups,
                c.cond_predict_scale,
                self.dtype,
                self.conv_impl,
                name=name,
            )
            return mod(x, cond, film.get(name), film_only)

        if film_only:
            return {name: block(f, name, None, True) for name, f in unet_blocks(c)}

        x = x.astype(self.dtype)
        skips = []
        for op in unet_plan(c):
            if op.kind == "res":
                x = block(op.features, op.name, x)
            elif op.kind == "res_skip":
                x = block(op.features, op.name, jnp.concatenate([x, skips.pop()], axis=-1))
            elif op.kind == "skip":
                skips.append(x)
            elif op.kind == "down":
                x = Conv1D(op.features, 3, 2, 1, self.dtype, self.conv_impl, name=op.name)(x)
            elif op.kind == "up":
                x = ConvTranspose1d(op.features, dtype=self.dtype, name=op.name)(x)
            else:  # "final"
                x = Conv1dBlock(
                    op.features, c.kernel_size, c.n_groups, self.dtype, self.conv_impl, name=op.name
                )(x)
        x = Conv1D(c.input_dim, 1, dtype=self.dtype, impl="matmul", name="final_conv")(x)
        return x.astype(jnp.float32)
