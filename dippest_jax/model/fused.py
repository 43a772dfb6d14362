"""ConditionalUnet1D's denoising step in a few fused Pallas kernels (``ExecConfig(conv="pallas")``).

At one environment a denoising step is bound by how many kernels it launches, not by their work
(``docs/benchmarks.md``): XLA runs each of the U-Net's residual blocks as ~12 kernels (tap
stacking, GEMM, two GroupNorm reductions, normalise + Mish + FiLM, ...). Here each
``Conv1dBlock`` -- convolution, bias, GroupNorm, Mish and what follows it in the block (FiLM, or
the residual branch and the add) -- is one kernel, and so is each down- and upsampling
convolution: 29 Pallas kernels a step for the shipped (64, 128, 256) network instead of ~180.
A block with a big convolution (``KernelConfig.split_k``, ``split_min_terms``: all but the first
block of the shipped network, so ~50 kernels a step) is two: the convolution split over
input-channel slices, then the rest. In the sampler's loop one more kernel ends the step
(``KernelConfig.fused_tail``, ``denoise_step``): the final 1x1 convolution, the scheduler's
update from its coefficient table and the inpainting, where XLA would run ~3 fusions.

Launch and tiling come from a :class:`dippest_jax.exec.KernelConfig` passed down the calls (a
static part of the sampler's config), never from module state. The U-Net's topology is
:func:`dippest_jax.model.networks.unet_plan`, the same list the Flax module walks.

The result equals :class:`dippest_jax.model.networks.ConditionalUnet1D`'s (``film`` given) up to
float rounding (``tests/test_fused.py``). The kernels are written for Pallas' Triton backend (GPU);
elsewhere they run in Pallas' interpreter, which is exact but slow: use them on a GPU.

**Layout.** Between kernels a path's activations live in a zero-padded buffer [N, R, C]: the
T valid rows start at row ``HALO`` and every other row is zero, so a convolution reads its
shifted taps as plain slices (no padding copies) and a kernel's output is the next one's input
as it is. A kernel computes ``max(T, MIN_ROWS)`` rows (Triton's dot needs 16; rows past T are
masked out of the statistics and written as zeros). ``R = max(T, MIN_ROWS) + 2 * HALO + TAIL``.

**Grid.** One program per (path, tile of output channels); a tile holds whole GroupNorm groups,
so a program has its groups' statistics to itself.

Only the hoisted-FiLM loop of the sampler uses this (FiLM vectors precomputed per step, see
``model.film_table``); the FiLM table is read inside the kernels at the step's index, so no
per-step slicing kernels run.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pltriton

from dippest_jax.exec import KernelConfig
from dippest_jax.model.config import UNetConfig
from dippest_jax.model.networks import GN_EPS, unet_plan

HALO = 8  # zero rows before the valid rows (>= the convolution's padding, even)
TAIL = 24  # zero rows after the computed rows (room for the taps' and the pairs' reads)
MIN_ROWS = 16  # Triton's dot needs >= 16 rows
IN_PAD = 16  # the path's 2 input channels (and residual inputs) padded to this, for the dot
DEFAULT_KERNELS = KernelConfig()


def rows_of(t: int) -> int:
    """Rows computed for a level of T valid rows."""
    return max(t, MIN_ROWS)


def buffer_rows(t: int) -> int:
    return rows_of(t) + 2 * HALO + TAIL


def _pow2_chunks(n: int):
    """n as a sum of powers of two, largest first: Triton tensors have power-of-two shapes."""
    out, p = [], 1 << max(n.bit_length() - 1, 0)
    while n:
        if p <= n:
            out.append(p)
            n -= p
        p >>= 1
    return out


def _zero_rows(o_ref, b, start: int, n: int, c0, ct: int, dtype):
    for size in _pow2_chunks(n):
        o_ref[b, pl.ds(start, size), pl.ds(c0, ct)] = jnp.zeros((size, ct), dtype)
        start += size


def _mish(y):
    sp = jnp.maximum(y, 0.0) + jnp.log(1.0 + jnp.exp(-jnp.abs(y)))  # softplus, stable
    return y * jnp.tanh(sp)


def _chunk(c: int, rows: int, chunk_elems: int = DEFAULT_KERNELS.chunk_elems) -> int:
    """Input channels per dot: all of them where the slice is small (the deep, short levels),
    fewer, down to 16, where it is long (at most ``chunk_elems`` rows x channels)."""
    ck = 16
    while ck < c and 2 * ck * rows <= chunk_elems and c % (2 * ck) == 0:
        ck *= 2
    return min(ck, c)


def _tile(c_out: int, group: int) -> int:
    """Output channels per program: whole groups, at least 16 (the dot's minimum)."""
    return max(group, 16) if c_out % max(group, 16) == 0 else c_out


def _dot_taps(x_refs, w_ref, bs, row0, n_rows: int, c0, ct: int, k: int, dt, kc, splits=1, sl=None):
    """For each path b of ``bs``: sum_j sum_inputs x[b, row0 + j : row0 + j + n_rows, channels]
    @ w[j, those channels, c0 : c0 + ct] -> a list of [n_rows, ct] float32, one a path. The
    weight chunks are loaded once for all of ``bs``. ``splits`` > 1: only slice ``sl`` (of
    ``splits``) of each input's channels.

    With ``kc.num_stages`` > 1 the input-channel chunks of each input are a ``fori_loop`` (so
    Triton can pipeline their loads over that many stages); otherwise a static chain."""
    accs = tuple(jnp.zeros((n_rows, ct), jnp.float32) for _ in bs)
    off = 0
    for x_ref in x_refs:
        c_in = x_ref.shape[-1]
        cs = c_in // splits
        ck = _chunk(cs, n_rows, kc.chunk_elems)
        base = 0 if splits == 1 else pl.multiple_of(sl * cs, cs)

        def chunk(cc, accs, off=off, x_ref=x_ref, ck=ck, base=base):
            accs = list(accs)
            for j in range(k):
                ws = w_ref[j, pl.ds(off + base + cc, ck), pl.ds(c0, ct)].astype(dt)
                for q, b in enumerate(bs):
                    xs = x_ref[b, pl.ds(row0 + j, n_rows), pl.ds(base + cc, ck)].astype(dt)
                    accs[q] += jnp.dot(xs, ws, preferred_element_type=jnp.float32)
            return tuple(accs)

        if kc.num_stages > 1 and cs // ck > 1:
            body = lambda i, a, chunk=chunk, ck=ck: chunk(pl.multiple_of(i * ck, ck), a)
            accs = jax.lax.fori_loop(0, cs // ck, body, accs)
        else:
            for cc in range(0, cs, ck):
                accs = chunk(cc, accs)
        off += c_in
    return list(accs)


def _paths() -> list:
    """The path of this program (one a program: several measured slower on an H100)."""
    return [pl.program_id(0)]


def _partial_kernel(*refs, n_in, t, k, ct, splits, dt, kc):
    """One slice of a split convolution (``kc.split_k``): for the program's path, channel tile
    and slice s, sum_j sum_inputs x[:, slice s of the input's channels] @ w[j, those channels,
    tile] -> partials[s, path, :, tile]. refs: inputs (n_in), w, out [S, N, rows, C_out]."""
    xs, w_ref, o_ref = refs[:n_in], refs[n_in], refs[n_in + 1]
    bs = _paths()
    c0 = pl.program_id(1) * ct
    sl = pl.program_id(2)
    n = rows_of(t)
    accs = _dot_taps(xs, w_ref, bs, HALO - k // 2, n, c0, ct, k, dt, kc, splits, sl)
    for b, acc in zip(bs, accs, strict=True):
        o_ref[sl, b, pl.ds(0, n), pl.ds(c0, ct)] = acc


def _pop_rest(refs: list, film: bool, res: int, res_proj: bool) -> dict:
    """A block's refs after its convolution's: bias, gamma, beta, [film table, step index],
    [residual inputs..., [w_res, b_res]] (popped from the front of ``refs``)."""
    r = {k: refs.pop(0) for k in ("b", "g", "be")}
    if film:
        r["f"], r["s"] = refs.pop(0), refs.pop(0)
    r["res"] = [refs.pop(0) for _ in range(res)]
    if res and res_proj:
        r["wr"], r["br"] = refs.pop(0), refs.pop(0)
    return r


def _block_kernel(*refs, n_in, t, k, group, ct, film, res, res_proj, dt, kc, splits=0):
    """Conv1d(k, 'same') + bias -> GroupNorm -> Mish [-> FiLM] [+ residual] for one path and
    one channel tile. refs: inputs (n_in), w, bias, gamma, beta, [film table, step
    index], [residual inputs..., [w_res, b_res]], out. ``splits`` > 0: the convolution is
    given, as that many partial sums (the single input [S, N, rows, C_out] of
    ``_partial_kernel``; w is then not among the refs)."""
    refs = list(refs)
    xs = [refs.pop(0) for _ in range(n_in)]
    w_ref = None if splits else refs.pop(0)
    rest = _pop_rest(refs, film, res, res_proj)
    (o_ref,) = refs
    bs = _paths()
    c0 = pl.program_id(1) * ct
    n = rows_of(t)
    if splits:
        accs = []
        for b in bs:
            acc = jnp.zeros((n, ct), jnp.float32)
            for sl in range(splits):
                acc += xs[0][sl, b, pl.ds(0, n), pl.ds(c0, ct)]
            accs.append(acc)
    else:
        accs = _dot_taps(xs, w_ref, bs, HALO - k // 2, n, c0, ct, k, dt, kc)
    _epilogue(accs, bs, rest, o_ref, t=t, group=group, ct=ct, c0=c0, film=film, dt=dt, kc=kc)


def _epilogue(accs, bs, rest: dict, o_ref, *, t, group, ct, c0, film, dt, kc):
    """The block after its convolution, for each path b of ``bs`` (accs: its [rows, ct] float32
    convolution): bias -> GroupNorm -> Mish [-> FiLM] [+ residual] -> o_ref's channel tile."""
    c_out = o_ref.shape[-1]
    n = rows_of(t)
    r_refs = rest["res"]
    if r_refs and "wr" in rest:
        r_accs = _dot_taps(r_refs, rest["wr"], bs, HALO, n, c0, ct, 1, dt, kc)
    bias = rest["b"][pl.ds(c0, ct)].astype(jnp.float32)[None, :]
    gamma = rest["g"][pl.ds(c0, ct)].astype(jnp.float32)[None, :]
    beta = rest["be"][pl.ds(c0, ct)].astype(jnp.float32)[None, :]

    # GroupNorm over the valid rows of each group in this tile (two-pass, as flax's default)
    row_ok = jax.lax.broadcasted_iota(jnp.int32, (n, ct), 0) < t
    gid = jax.lax.div(jax.lax.broadcasted_iota(jnp.int32, (ct,), 0), jnp.int32(group))
    count = float(t * group)

    def per_group(v):  # [ct] column sums -> [ct]: each column's group total
        tot = jnp.zeros((ct,), jnp.float32)
        for g in range(ct // group):
            tot += jnp.where(gid == g, jnp.sum(jnp.where(gid == g, v, 0.0)), 0.0)
        return tot

    for q, b in enumerate(bs):
        acc = accs[q] + bias
        mean = per_group(jnp.sum(jnp.where(row_ok, acc, 0.0), axis=0)) / count
        d = jnp.where(row_ok, acc - mean[None, :], 0.0)
        var = per_group(jnp.sum(d * d, axis=0)) / count
        y = d * jax.lax.rsqrt(var + GN_EPS)[None, :]
        y = _mish(y * gamma + beta)
        if film:
            s = rest["s"][0]
            scale = rest["f"][s, pl.ds(c0, ct)].astype(jnp.float32)
            shift = rest["f"][s, pl.ds(c_out + c0, ct)].astype(jnp.float32)
            y = scale[None, :] * y + shift[None, :]
        if r_refs:
            if "wr" in rest:
                y += r_accs[q] + rest["br"][pl.ds(c0, ct)].astype(jnp.float32)[None, :]
            else:
                y += r_refs[0][b, pl.ds(HALO, n), pl.ds(c0, ct)].astype(jnp.float32)
        y = jnp.where(row_ok, y, 0.0).astype(o_ref.dtype)
        o_ref[b, pl.ds(HALO, n), pl.ds(c0, ct)] = y
        _zero_rows(o_ref, b, 0, HALO, c0, ct, o_ref.dtype)
        _zero_rows(o_ref, b, HALO + n, o_ref.shape[1] - HALO - n, c0, ct, o_ref.dtype)


def _down_kernel(x_ref, w_ref, b_ref, o_ref, *, t_out, ct, dt, chunk_elems):
    """Conv1d(k=3, stride 2, padding 1) on the pairs view of the input ([R / 2, 2C]: row pair
    i = rows 2i, 2i + 1): output t reads rows 2t - 1, 2t, 2t + 1 of the valid rows."""
    c = x_ref.shape[-1] // 2
    b = pl.program_id(0)
    c0 = pl.program_id(1) * ct
    n = rows_of(t_out)
    q = HALO // 2  # the pair of the first valid row
    acc = jnp.zeros((n, ct), jnp.float32)
    ck = _chunk(c, n, chunk_elems)
    for j, (r0, half) in enumerate(((q - 1, 1), (q, 0), (q, 1))):
        for cc in range(0, c, ck):
            xs = x_ref[b, pl.ds(r0, n), pl.ds(half * c + cc, ck)].astype(dt)
            ws = w_ref[j, pl.ds(cc, ck), pl.ds(c0, ct)].astype(dt)
            acc += jnp.dot(xs, ws, preferred_element_type=jnp.float32)
    acc += b_ref[pl.ds(c0, ct)].astype(jnp.float32)[None, :]
    row_ok = jax.lax.broadcasted_iota(jnp.int32, (n, ct), 0) < t_out
    o_ref[b, pl.ds(HALO, n), pl.ds(c0, ct)] = jnp.where(row_ok, acc, 0.0).astype(o_ref.dtype)
    _zero_rows(o_ref, b, 0, HALO, c0, ct, o_ref.dtype)
    _zero_rows(o_ref, b, HALO + n, o_ref.shape[1] - HALO - n, c0, ct, o_ref.dtype)


def _up_kernel(x_ref, w_ref, b_ref, o_ref, *, t_in, ct, dt, chunk_elems):
    """torch ConvTranspose1d(k=4, stride 2, padding 1) into the pairs view of the output
    ([R' / 2, 2C]): y[2i] = x[i-1] w3 + x[i] w1, y[2i+1] = x[i] w2 + x[i+1] w0."""
    c_in = x_ref.shape[-1]
    c = o_ref.shape[-1] // 2
    b = pl.program_id(0)
    c0 = pl.program_id(1) * ct
    n = rows_of(t_in)
    q = HALO // 2
    row_ok = jax.lax.broadcasted_iota(jnp.int32, (n, ct), 0) < t_in
    bias = b_ref[pl.ds(c0, ct)].astype(jnp.float32)[None, :]
    ck = _chunk(c_in, n, chunk_elems)
    for half, taps in ((0, ((-1, 3), (0, 1))), (1, ((0, 2), (1, 0)))):
        acc = jnp.zeros((n, ct), jnp.float32)
        for shift, tap in taps:
            for cc in range(0, c_in, ck):
                xs = x_ref[b, pl.ds(HALO + shift, n), pl.ds(cc, ck)].astype(dt)
                ws = w_ref[tap, pl.ds(cc, ck), pl.ds(c0, ct)].astype(dt)
                acc += jnp.dot(xs, ws, preferred_element_type=jnp.float32)
        y = jnp.where(row_ok, acc + bias, 0.0).astype(o_ref.dtype)
        o_ref[b, pl.ds(q, n), pl.ds(half * c + c0, ct)] = y
        _zero_rows(o_ref, b, 0, q, half * c + c0, ct, o_ref.dtype)
        rest = o_ref.shape[1] - q - n
        _zero_rows(o_ref, b, q + n, rest, half * c + c0, ct, o_ref.dtype)


def _call(kernel, grid, out_shape, args, interpret: bool, kc: KernelConfig):
    kw = {}
    if not interpret:
        kw["compiler_params"] = pltriton.CompilerParams(
            num_warps=kc.num_warps, num_stages=kc.num_stages
        )
    return pl.pallas_call(kernel, out_shape=out_shape, grid=grid, interpret=interpret, **kw)(*args)


def conv_block(
    xs, p, t, group, *, film=None, residual=None, dtype=jnp.float32, interpret=False,
    out_dtype=None, kernels: KernelConfig = DEFAULT_KERNELS,
):  # fmt: skip
    """One fused Conv1dBlock on layout buffers. xs: inputs [N, R, C_i] (channels concatenated);
    p: {"conv": {kernel [K, sum C_i, C_out], bias}, "norm": {scale, bias}}; film: (table [S,
    2 C_out], step index [1] int32) or None; residual: (inputs, {kernel [1, C, C_out], bias} or
    None for the identity) or None -> [N, R, C_out]."""
    kc = kernels
    w, bias = p["conv"]["kernel"], p["conv"]["bias"]
    c_out = w.shape[-1]
    ct = _tile(c_out, group)
    n_b, r = xs[0].shape[:2]
    splits = _splits(xs, w.shape[0], kc)
    out = jax.ShapeDtypeStruct((n_b, r, c_out), out_dtype or xs[0].dtype)
    if splits:
        part = partial(
            _partial_kernel, n_in=len(xs), t=t, k=w.shape[0], ct=ct, splits=splits, dt=dtype,
            kc=kc,
        )  # fmt: skip
        shape = jax.ShapeDtypeStruct((splits, n_b, rows_of(t), c_out), jnp.float32)
        xs = [_call(part, (n_b, c_out // ct, splits), shape, [*xs, w], interpret, kc)]
        args = [*xs, bias, p["norm"]["scale"], p["norm"]["bias"]]
    else:
        args = [*xs, w, bias, p["norm"]["scale"], p["norm"]["bias"]]
    if film is not None:
        args += list(film)
    n_res, proj = 0, False
    if residual is not None:
        r_in, rp = residual
        args += list(r_in)
        n_res = len(r_in)
        if rp is not None:
            args += [rp["kernel"], rp["bias"]]
            proj = True
    kw = dict(
        n_in=len(xs),
        t=t,
        k=w.shape[0],
        group=group,
        ct=ct,
        film=film is not None,
        res=n_res,
        res_proj=proj,
        dt=dtype,
        kc=kc,
        splits=splits,
    )
    return _call(partial(_block_kernel, **kw), (n_b, c_out // ct), out, args, interpret, kc)


def _splits(xs, k: int, kc: KernelConfig) -> int:
    """How many input-channel slices a block's convolution is split into (0: not split):
    ``kc.split_k``, halved until every input's channels divide into slices of >= 16, for
    convolutions of at least ``kc.split_min_terms`` terms."""
    chans = [x.shape[-1] for x in xs]
    if kc.split_k < 2 or k * sum(chans) < kc.split_min_terms:
        return 0
    s = kc.split_k
    while s > 1 and not all(c % s == 0 and c // s >= 16 for c in chans):
        s //= 2
    return s if s > 1 else 0


def downsample(x, p, t_in, *, dtype=jnp.float32, interpret=False, kernels=DEFAULT_KERNELS):
    n_b, r, c = x.shape
    c_out = p["kernel"].shape[-1]
    ct = _tile(c_out, 32)
    pairs = x.reshape(n_b, r // 2, 2 * c)
    kern = partial(_down_kernel, t_out=t_in // 2, ct=ct, dt=dtype, chunk_elems=kernels.chunk_elems)
    out = jax.ShapeDtypeStruct((n_b, buffer_rows(t_in // 2), c_out), x.dtype)
    args = [pairs, p["kernel"], p["bias"]]
    return _call(kern, (n_b, c_out // ct), out, args, interpret, kernels)


def upsample(x, p, t_in, *, dtype=jnp.float32, interpret=False, kernels=DEFAULT_KERNELS):
    n_b, _, _ = x.shape
    c_out = p["kernel"].shape[-1]
    ct = _tile(c_out, 32)
    r_out = buffer_rows(2 * t_in)
    kern = partial(_up_kernel, t_in=t_in, ct=ct, dt=dtype, chunk_elems=kernels.chunk_elems)
    out = jax.ShapeDtypeStruct((n_b, r_out // 2, 2 * c_out), x.dtype)
    y = _call(kern, (n_b, c_out // ct), out, [x, p["kernel"], p["bias"]], interpret, kernels)
    return y.reshape(n_b, r_out, c_out)


def to_layout(x, channels: int | None = None):
    """[N, T, C] -> the zero-padded layout buffer [N, buffer_rows(T), channels or C]."""
    n_b, t, c = x.shape
    c_pad = (channels or c) - c
    return jnp.pad(x, ((0, 0), (HALO, buffer_rows(t) - HALO - t), (0, c_pad)))


def from_layout(buf, t: int):
    return buf[:, HALO : HALO + t]


def prepare_params(unet_params: dict) -> dict:
    """The U-Net's weights as the kernels read them: the first block's input channels of the
    path's 2 coordinates zero-padded to ``IN_PAD`` (those of local map features, which follow
    them, kept), and (for ``denoise_step``'s tail kernel)
    the final 1x1 convolution as "final_tail": kernel [F, IN_PAD], bias [IN_PAD], its output
    channels zero-padded. Computed once per planning call, outside the denoising loop (the
    sampler passes its loop's weights, already cast for bf16; the kernels cast what they load
    to the compute dtype either way)."""
    first = unet_params["down0_res0"]
    d = unet_params["final_conv"]["bias"].shape[0]  # the path's channels (input_dim)

    def pad(w):  # [K, d (+ local_dim), F]: the path's rows padded, the local features' kept
        return jnp.concatenate([jnp.pad(w[:, :d], ((0, 0), (0, IN_PAD - d), (0, 0))), w[:, d:]], 1)

    conv = first["block0"]["conv"]
    new = {**first, "block0": {**first["block0"], "conv": {**conv, "kernel": pad(conv["kernel"])}}}
    if "residual" in first:
        new["residual"] = {**first["residual"], "kernel": pad(first["residual"]["kernel"])}
    fin = unet_params["final_conv"]
    d = fin["bias"].shape[0]
    tail = {
        "kernel": jnp.pad(fin["kernel"][0], ((0, 0), (0, IN_PAD - d))),
        "bias": jnp.pad(fin["bias"], (0, IN_PAD - d)),
    }
    return {**unet_params, "down0_res0": new, "final_tail": tail}


def check_config(cfg: UNetConfig, horizon: int) -> None:
    """What the kernels need: power-of-two levels (Triton's tensor shapes), FiLM with scale and
    bias, and channel counts that split into whole GroupNorm groups."""
    if horizon & (horizon - 1):
        raise ValueError(f"horizon: conv='pallas' needs a power of two, got {horizon}")
    if not cfg.cond_predict_scale:
        raise ValueError("exec.conv: 'pallas' needs cond_predict_scale=True (FiLM scale and bias)")
    if cfg.input_dim > IN_PAD:
        raise ValueError(f"exec.conv: 'pallas' needs input_dim <= {IN_PAD}, got {cfg.input_dim}")
    ld = cfg.local_dim
    if ld and (ld % 16 or ld & (ld - 1)):
        raise ValueError(
            f"local_dim: conv='pallas' needs local map features of a power of two >= 16 "
            f"channels, got {ld}"
        )
    for f in cfg.down_dims:
        if f % 16 or f & (f - 1):
            raise ValueError(
                f"down_dims: conv='pallas' needs powers of two >= 16, got {cfg.down_dims}"
            )


def supports(cfg: UNetConfig, horizon: int) -> bool:
    """Whether :func:`check_config` accepts this network and horizon."""
    try:
        check_config(cfg, horizon)
    except ValueError:
        return False
    return True


def unet_eps(
    cfg: UNetConfig, fp: dict, x, film: dict, s_idx, *, local=None, dtype=jnp.float32,
    interpret=None, kernels: KernelConfig = DEFAULT_KERNELS,
):  # fmt: skip
    """x [N, T, input_dim] (network frame), fp from :func:`prepare_params`, film {block: [S, n]}
    (the step table shared by the N paths, ``model.film_table``), s_idx [1] int32: the step's
    row of it; local [N, T, local_dim] (the local map features at the waypoints,
    ``model.local_features``) for a network that reads them -> eps [N, T, input_dim] float32."""
    t = x.shape[1]
    act = jnp.float32 if dtype == jnp.float32 else dtype
    buf = to_layout(x.astype(act), IN_PAD)
    extra = local_inputs(cfg, local, act)
    h = _trunk(cfg, fp, buf, t, film, s_idx, dtype, interpret, kernels, extra)
    w, b = fp["final_conv"]["kernel"], fp["final_conv"]["bias"]
    y = from_layout(h, t).astype(jnp.float32) @ w[0].astype(jnp.float32) + b
    return y


def local_inputs(cfg: UNetConfig, local, act) -> list:
    """The local map features [N, T, local_dim] as the first block's second input (a layout
    buffer), [] for a network without them; checked against ``cfg.local_dim``."""
    if bool(cfg.local_dim) != (local is not None):
        raise ValueError(
            f"local: this network reads {cfg.local_dim} local map features per waypoint; got "
            f"{'none' if local is None else local.shape[-1]}"
        )
    if local is None:
        return []
    if local.shape[-1] != cfg.local_dim:
        raise ValueError(f"local: expected {cfg.local_dim} channels, got {local.shape[-1]}")
    return [to_layout(local.astype(act))]


def _trunk(cfg: UNetConfig, fp: dict, h, t: int, film: dict, s_idx, dtype, interpret, kc,
           extra=()):  # fmt: skip
    """The U-Net up to its final 1x1 convolution, walking :func:`unet_plan`: the layout buffer
    [N, R, IN_PAD] of a step's input (and ``extra``, the local map features' buffer, which the
    first block reads after it) -> the final block's output buffer [N, R, down_dims[0]]."""
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    check_config(cfg, t)
    g = lambda f: f // cfg.n_groups
    kw = dict(dtype=dtype, interpret=interpret, kernels=kc)

    def res_block(inputs, name, t):
        p = fp[name]
        f = p["block0"]["conv"]["kernel"].shape[-1]
        h = conv_block(inputs, p["block0"], t, g(f), film=(film[name], s_idx), **kw)
        return conv_block([h], p["block1"], t, g(f), residual=(inputs, p.get("residual")), **kw)

    skips, inputs = [], [h, *extra]  # the first block reads the path and its features
    for op in unet_plan(cfg):
        if op.kind == "res":
            h = res_block(inputs or [h], op.name, t)
            inputs = None
        elif op.kind == "res_skip":
            h = res_block([h, skips.pop()], op.name, t)
        elif op.kind == "skip":
            skips.append(h)
        elif op.kind == "down":
            h = downsample(h, fp[op.name], t, **kw)
            t //= 2
        elif op.kind == "up":
            h = upsample(h, fp[op.name], t, **kw)
            t *= 2
        else:  # "final"
            h = conv_block([h], fp[op.name], t, g(op.features), **kw)
    return h


# the scheduler's update as ``denoise_step`` applies it, one row of the scheduler's coefficient
# table a step (dippest_jax.diffusion.schedulers.coefficient_table, passed in):
# x0 = clip((x - Q eps) / P), x_prev = A x0 + B x + C eps + D z
N_COEFS = 6
_COEF_PAD = 8  # a row's length in the kernel's table (a power of two, for Triton)


def _tail_kernel(*refs, t, d, clip, noise, inpaint):
    """Final 1x1 conv + the scheduler's update + inpainting for one path -> the next step's
    input buffer. refs: h [N, R, F], w [F, IN_PAD], b [IN_PAD], x [N, R, IN_PAD], coef [S, 8],
    step index [1], [z [S, N, rows, IN_PAD]], pins [N, 2, IN_PAD], out [N, R, IN_PAD]."""
    refs = list(refs)
    h_ref, w_ref, b_ref, x_ref, c_ref, s_ref = (refs.pop(0) for _ in range(6))
    z_ref = refs.pop(0) if noise else None
    p_ref, o_ref = refs
    b = pl.program_id(0)
    n = rows_of(t)
    s = s_ref[0]
    c = IN_PAD
    hs = h_ref[b, pl.ds(HALO, n), :].astype(jnp.float32)
    eps = jnp.dot(hs, w_ref[...].astype(jnp.float32), preferred_element_type=jnp.float32)
    eps = eps + b_ref[...].astype(jnp.float32)[None, :]
    x = x_ref[b, pl.ds(HALO, n), :].astype(jnp.float32)
    row = c_ref[s, pl.ds(0, _COEF_PAD)]
    idx = jax.lax.broadcasted_iota(jnp.int32, (_COEF_PAD,), 0)
    k = [jnp.sum(jnp.where(idx == i, row, 0.0)) for i in range(N_COEFS)]
    x0 = (x - k[1] * eps) / k[0]
    if clip is not None:
        x0 = jnp.clip(x0, -clip, clip)
    y = k[2] * x0 + k[3] * x + k[4] * eps
    if noise:
        y = y + k[5] * z_ref[s, b, pl.ds(0, n), :]
    r = jax.lax.broadcasted_iota(jnp.int32, (n, c), 0)
    if inpaint:
        y = jnp.where(r == 0, p_ref[b, 0, :][None, :], y)
        y = jnp.where(r == t - 1, p_ref[b, 1, :][None, :], y)
    col = jax.lax.broadcasted_iota(jnp.int32, (n, c), 1)
    y = jnp.where((r < t) & (col < d), y, 0.0).astype(o_ref.dtype)
    o_ref[b, pl.ds(HALO, n), :] = y
    _zero_rows(o_ref, b, 0, HALO, 0, c, o_ref.dtype)
    _zero_rows(o_ref, b, HALO + n, o_ref.shape[1] - HALO - n, 0, c, o_ref.dtype)


def denoise_step(
    cfg: UNetConfig,
    fp: dict,
    xb,
    t: int,
    film: dict,
    s_idx,
    coef,
    pins,
    *,
    z=None,
    clip=None,
    inpaint=True,
    local=None,
    dtype=jnp.float32,
    interpret=None,
    kernels: KernelConfig = DEFAULT_KERNELS,
):
    """One whole reverse step on the layout buffer xb [N, R, IN_PAD] of N paths of T = ``t``
    points (``to_layout(x, IN_PAD)``): the U-Net, then one kernel for its final 1x1 convolution,
    the update x_prev = A clip((x - Q eps) / P) + B x + C eps + D z with row ``s_idx`` of
    ``coef`` [S, 6] (the scheduler's ``coefficient_table``) and the inpainting (``pins`` [N, 2,
    IN_PAD]: each path's first and last point, zero-padded) -> the next step's buffer. z [S, N,
    rows_of(t), IN_PAD] (zero-padded noise of every step) or None; clip: the x0 clip range or
    None; local [N, T, local_dim]: the local map features at this step's waypoints, for a
    network that reads them."""
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    act = jnp.float32 if dtype == jnp.float32 else dtype
    extra = local_inputs(cfg, local, act)
    h = _trunk(cfg, fp, xb.astype(act), t, film, s_idx, dtype, interpret, kernels, extra)
    tail = fp["final_tail"]  # padded once, in prepare_params
    coef = jnp.pad(coef.astype(jnp.float32), ((0, 0), (0, _COEF_PAD - coef.shape[-1])))
    args = [h, tail["kernel"], tail["bias"], xb, coef, s_idx] + ([z] if z is not None else [])
    args.append(pins)
    d = cfg.input_dim
    kern = partial(_tail_kernel, t=t, d=d, clip=clip, noise=z is not None, inpaint=inpaint)
    out = jax.ShapeDtypeStruct(xb.shape, xb.dtype)
    return _call(kern, (xb.shape[0],), out, args, interpret, kernels)
