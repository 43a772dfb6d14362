"""The learned-cost wavefront's sweeps as one Pallas kernel (``ExecConfig(wave_impl="pallas")``).

:func:`dippest_jax.model.networks.wavefront` in XLA runs each Bellman-Ford sweep as a pass over
the two fields and the eight step costs in memory: at batch 4,096 on 50x50 cells, 128 sweeps are
about 15 MB a map and half of a batch plan's time (``docs/speedups.md``, "Where the time goes"),
and every map runs as many sweeps as the slowest map of the batch needs. Here one program
propagates one map: its cells are one register tensor a field, each sweep gathers every cell's
eight neighbours from the map's own buffer (a few kB, in the SM's cache), takes the least of
``neighbour + step`` as the XLA sweep does, and writes the cells back between two block
barriers; the program stops after the first sweep that changed no cell of its map, or after
``sweeps``. Each sweep is the XLA sweep's arithmetic (the same additions, an exact minimum), so
the fields equal :func:`wavefront`'s bit for bit for every ``check``
(``tests/test_local_features.py``). Written for Pallas' Triton backend; elsewhere it runs in
Pallas' interpreter (exact, slow). Triton's shapes are powers of two: a map's ``h w`` cells are
padded to one (or, with ``parts``, split into a few: :func:`lane_parts`), the padding lanes
repeating the last cell (they compute and write its value, never another's). On a GPU a sweep
count carries the early stop: a while loop whose condition is a block reduction's flag crashed
Triton on an H200 (jax 0.11.2; ``experiments/device/pallas_probe.py``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

_LANES = 8  # the seed row: the fields' seed cells, flat


def num_warps(cells: int) -> int:
    """Triton warps for a map of ``cells`` cells (padded to a power of two): about eight lanes
    a thread, so the eight step costs stay in registers, between 4 and 32 warps."""
    n = 1 << max(cells - 1, 1).bit_length()
    return int(min(32, max(4, n // 256)))


def lane_parts(cells: int, parts: int = 1) -> tuple[tuple[int, int], ...]:
    """A map's ``cells`` flat cells as at most ``parts`` register tensors, each a power of two
    long (Triton's shapes): (first cell, lanes) each. One part pads the map to the next power of
    two (2,500 cells: 4,096 lanes); more take the largest power of two that fits, then the next
    of the rest, ..., the last padded (2,500 in two: 2,048 + 512 lanes)."""
    if parts < 1:
        raise ValueError(f"parts: expected >= 1, got {parts}")
    out, first = [], 0
    while first < cells:
        rest = cells - first
        if len(out) == parts - 1:  # the last part: the rest, padded
            n = 1 << max(rest - 1, 0).bit_length()
        else:
            n = 1 << (rest.bit_length() - 1)
        out.append((first, n))
        first += n
    return tuple(out)


def _kernel(
    h: int, w: int, n_seeds: int, sweeps: int, big: float, interpret: bool, early_stop: bool,
    hold_steps: bool, parts: tuple, seed_ref, step_ref, d_ref,
):  # fmt: skip
    """One map: seed_ref [_LANES] int32 (the seeds' flat cells), step_ref [8 h w] float32 (the
    step into each cell from its neighbour k, ``networks.WAVE_OFFSETS``), d_ref [S h w] float32
    (the fields: the map's buffer while it runs, the result after). ``parts``: the cells as
    register tensors, :func:`lane_parts`; each part's padding lanes repeat the map's last cell
    (they compute and write its value, never another's)."""
    from dippest_jax.model.networks import WAVE_OFFSETS

    def barrier():  # the block's threads in step (the interpreter runs them in order)
        if not interpret:
            from jax.experimental.pallas import triton as plt

            plt.debug_barrier()

    hw = h * w
    nk = len(WAVE_OFFSETS)
    cells = [
        jnp.minimum(first + jax.lax.broadcasted_iota(jnp.int32, (n,), 0), hw - 1)
        for first, n in parts
    ]
    lane = jax.lax.broadcasted_iota(jnp.int32, (_LANES,), 0)
    row = seed_ref[pl.ds(0, _LANES)]
    seeds = [jnp.sum(jnp.where(lane == s, row, 0)) for s in range(n_seeds)]
    load_steps = lambda: [[step_ref[k * hw + c] for k in range(nk)] for c in cells]
    held = load_steps() if hold_steps else None

    yx = [(c // w, c % w) for c in cells]

    def neighbours(y, x):  # each neighbour's flat cell (clamped onto the map), whether on it
        out = []
        for dy, dx in WAVE_OFFSETS:
            ny, nx = y + dy, x + dx
            ok = (ny >= 0) & (ny < h) & (nx >= 0) & (nx < w)
            out.append((jnp.clip(ny, 0, h - 1) * w + jnp.clip(nx, 0, w - 1), ok))
        return out

    # d[part][seed]: each part's cells of each field
    d = tuple(tuple(jnp.where(c == s, 0.0, big).astype(jnp.float32) for s in seeds) for c in cells)
    for c, dp in zip(cells, d, strict=True):
        for s in range(n_seeds):
            d_ref[s * hw + c] = dp[s]
    barrier()

    def body(state):
        i, d = state
        # the step costs held in registers, or loaded from the map's buffer each sweep
        steps = held or load_steps()
        new = []
        for (y, x), dp, sp in zip(yx, d, steps, strict=True):
            nbs = neighbours(y, x)  # recomputed each sweep: integer work, fewer live registers
            news = []
            for s in range(n_seeds):
                m = None
                for (idx, ok), st in zip(nbs, sp, strict=True):
                    v = jnp.where(ok, d_ref[s * hw + idx], big) + st
                    m = v if m is None else jnp.minimum(m, v)
                news.append(jnp.minimum(dp[s], m))
            new.append(tuple(news))
        barrier()  # every neighbour read before any cell is written
        for c, nw in zip(cells, new, strict=True):
            for s in range(n_seeds):
                d_ref[s * hw + c] = nw[s]
        i = i + 1
        if early_stop:  # a block-wide test: did the sweep change a cell of the map?
            changed = None
            for dp, nw in zip(d, new, strict=True):
                less = nw[0] < dp[0]
                for s in range(1, n_seeds):
                    less = less | (nw[s] < dp[s])
                part = jnp.max(less.astype(jnp.int32))
                changed = part if changed is None else jnp.maximum(changed, part)
            # the count jumps to the end once nothing changed: Triton's while loop takes a
            # block reduction in its count, not as a flag of its own (which crashed it on an
            # H200: experiments/device/pallas_probe.py)
            i = jnp.where(changed > 0, i, sweeps)
        barrier()  # every cell written before the next sweep reads
        return i, tuple(new)

    if early_stop:
        jax.lax.while_loop(lambda state: state[0] < sweeps, body, (jnp.int32(0), d))
    else:  # every sweep (no block-wide test a sweep): the same fields
        jax.lax.fori_loop(0, sweeps, lambda _, st: body(st), (jnp.int32(0), d))


def wave_sweeps(
    steps, seeds, sweeps: int, big: float, *, warps: int | None = None,
    early_stop: bool = True, hold_steps: bool = True, parts: int = 1,
    interpret: bool | None = None,
):  # fmt: skip
    """steps [B, 8, h, w] float32 (``networks._wave_steps``), seeds [B, S, 2] int cells (x, y)
    -> [B, S, h, w] float32: the fields after at most ``sweeps`` Jacobi sweeps from 0 at the
    seeds and ``big`` elsewhere, each map stopping once a sweep changes none of its cells (the
    same fields as the XLA sweeps, unclipped). ``interpret`` None: Pallas' interpreter off the
    GPU. One program a map of ``warps`` Triton warps (None: :func:`num_warps`).
    ``early_stop`` False: every map runs all ``sweeps`` (a fixed loop; the same fields).
    ``hold_steps`` False: each sweep loads the step costs again instead of holding them in
    registers (fewer registers a thread; the same fields). ``parts`` > 1: a map's cells in up to
    that many register tensors (:func:`lane_parts`: 2,560 lanes for 50x50 cells in two, 4,096
    in one), fewer padding lanes (the same fields)."""
    b, k, h, w = steps.shape
    s = seeds.shape[1]
    if k != 8:
        raise ValueError(f"steps: expected [B, 8, h, w], got shape {steps.shape}")
    if s > _LANES:
        raise ValueError(f"seeds: expected at most {_LANES} seeds a map, got {s}")
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    hw = h * w
    flat = seeds[..., 1].astype(jnp.int32) * w + seeds[..., 0].astype(jnp.int32)  # [B, S]
    row = jnp.zeros((b, _LANES), jnp.int32).at[:, :s].set(flat)
    lp = lane_parts(hw, parts)
    kw = {}
    if not interpret:
        from jax.experimental.pallas import triton as pltriton

        nw = num_warps(sum(n for _, n in lp)) if warps is None else warps
        kw["compiler_params"] = pltriton.CompilerParams(num_warps=nw, num_stages=1)
    kern = lambda *refs: _kernel(h, w, s, sweeps, big, interpret, early_stop, hold_steps, lp, *refs)

    def one(r, st):
        return pl.pallas_call(
            kern,
            out_shape=jax.ShapeDtypeStruct((s * hw,), jnp.float32),
            grid=(1,),
            interpret=interpret,
            **kw,
        )(r, st)

    out = jax.vmap(one)(row, steps.astype(jnp.float32).reshape(b, 8 * hw))
    return out.reshape(b, s, h, w)
