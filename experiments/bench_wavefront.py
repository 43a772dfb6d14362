"""Time the learned-cost wavefront of ``LocalConfig.propagate`` (``model.networks.wavefront``).

    python experiments/bench_wavefront.py --grids 25:64 50:128 --out out/bench_wavefront.json

For each ``cells:sweeps`` pair: a batch of ``--batch`` square maps of that many cells a side,
random 8-neighbour costs, two seeds a map (as the planner's start and goal), and the median
over ``--repeats`` of the jitted forward pass, the forward and backward pass with the exact
tree-sum gradient (``_wave_bwd``, what training uses), and the forward and backward pass by
autodiff through the sweeps. Prints a table and writes JSON with the backend and device.
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import time
from pathlib import Path


def _grid(s: str) -> tuple[int, int]:
    try:
        cells, sweeps = (int(v) for v in s.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected CELLS:SWEEPS (e.g. 50:128), got {s!r}"
        ) from None
    if cells < 2 or sweeps < 1:
        raise argparse.ArgumentTypeError(f"expected cells >= 2 and sweeps >= 1, got {s!r}")
    return cells, sweeps


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--grids", type=_grid, nargs="+", default=[(25, 64), (50, 128)])
    p.add_argument("--batch", type=int, default=32, help="maps a batch (as in training)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default="out/bench_wavefront.json")
    args = p.parse_args(argv)
    if args.batch < 1 or args.repeats < 1:
        p.error(f"--batch, --repeats: expected >= 1, got {args.batch}, {args.repeats}")

    import jax
    import jax.numpy as jnp

    from dippest_jax.model.networks import _wave_forward, _wave_steps, wavefront

    def _unrolled(c, seeds, sweeps):
        return _wave_forward(_wave_steps(c), seeds, sweeps)[0]

    def timed(fn, x):
        jax.block_until_ready(fn(x))  # compile
        ts = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(x))
            ts.append(time.perf_counter() - t0)
        return 1e3 * sorted(ts)[len(ts) // 2]

    rows = []
    for cells, sweeps in args.grids:
        b = args.batch
        cost = jax.random.uniform(jax.random.key(0), (b, cells, cells, 8)) + 0.05
        seeds = jnp.stack(
            [jnp.zeros((b, 2), jnp.int32), jnp.full((b, 2), cells - 1, jnp.int32)], axis=1
        )

        def loss(f):
            return lambda c: jnp.sum(jnp.minimum(f(c), 4.0))

        ours = functools.partial(wavefront, seeds=seeds, sweeps=sweeps)
        unrolled = functools.partial(_unrolled, seeds=seeds, sweeps=sweeps)
        row = dict(
            cells=cells,
            sweeps=sweeps,
            batch=b,
            forward_ms=timed(jax.jit(ours), cost),
            grad_ms=timed(jax.jit(jax.grad(loss(ours))), cost),
            autodiff_grad_ms=timed(jax.jit(jax.grad(loss(unrolled))), cost),
        )
        rows.append(row)
        print(
            f"{cells}x{cells} cells, {sweeps} sweeps, batch {b}: forward {row['forward_ms']:.1f}"
            f" ms, forward + backward {row['grad_ms']:.1f} ms (autodiff through the sweeps "
            f"{row['autodiff_grad_ms']:.1f} ms)",
            flush=True,
        )
    dev = jax.devices()[0]
    meta = dict(
        backend=jax.default_backend(),
        device=getattr(dev, "device_kind", str(dev)),
        processor=platform.processor() or platform.machine(),
        jax=jax.__version__,
        date=time.strftime("%Y-%m-%d"),
        repeats=args.repeats,
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(dict(**meta, rows=rows), indent=1))
    print("| cells | sweeps | batch | forward | forward + backward | by autodiff |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['cells']}x{r['cells']} | {r['sweeps']} | {r['batch']} | {r['forward_ms']:.1f} ms"
            f" | {r['grad_ms']:.1f} ms | {r['autodiff_grad_ms']:.1f} ms |"
        )
    print(f"-> {out}")


if __name__ == "__main__":
    main()
