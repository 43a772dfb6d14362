"""The guidance's band steps alone (``dippest_jax.diffusion.guidance.descend``), the part of the
map-reading planner's DiPPeST frame that bounds it on a GPU (256 band steps in each of DDIM-10's
denoising steps: docs/speedups.md, "Against the targets"), in the library's form and in
variants that compute the same thing up to float rounding: the ``fori_loop`` unrolled ``k``
iterations at a time, and the four bilinear taps gathered in one ``take`` from the flattened
field. On the 2-core CPU they are within noise of one another (2026-12-20); on an H200 unrolling
16 made the loop 5.2x faster for 4 paths (docs/speedups.md), so the library now unrolls it on a
GPU (``ExecConfig.band_unroll``); "library" here is ``descend``'s one-at-a-time default.
"pallas" is the whole loop in one kernel a path (``ExecConfig.band_impl="pallas"``,
``dippest_jax.diffusion.band_pallas``; in Pallas' interpreter off a GPU, slow).

    python experiments/bench_descend.py --batches 4,4096 --unrolls 4,16,64 \
        --out out/bench_descend.json

Each variant is checked against the library's result first (max abs difference, pixels), then
timed: the median of ``--reps`` calls after compiling, one call being one denoising step's
band (``--iters`` steps, default 256, on paths of ``--points`` points in a 100x100 field of
8 channels, the route fields the recorded guidance reads), and the frame's share (10 calls).
"""

from __future__ import annotations

import argparse
import datetime
import json
import statistics
import time
from pathlib import Path


def variants(g, unrolls):
    """{name: fn(field [H, W, 8], p [T, 2]) -> [T, 2]} computing ``descend(g, field, p)``."""
    import jax
    import jax.numpy as jnp

    from dippest_jax.diffusion import guidance as G

    def body_of(sample):
        def run(field, p, unroll):
            t = p.shape[0]
            tau = jnp.arange(1, t - 1, dtype=jnp.float32) / max(t - 1, 1)

            def body(_, q):
                band = q[2:] - 2.0 * q[1:-1] + q[:-2]
                f = sample(field, q[1:-1])
                grad = f[:, :2] + g.progress * G._progress_grad(f[:, 2:8], tau)
                return q.at[1:-1].add(-g.scale * grad + g.smooth * band)

            return jax.lax.fori_loop(0, g.iters, body, p, unroll=unroll)

        return run

    def one_gather(field, p):  # the four taps in one gather from the flattened field
        h, w = field.shape[:2]
        x = jnp.clip(p[:, 0], 0.0, w - 1.0)
        y = jnp.clip(p[:, 1], 0.0, h - 1.0)
        x0 = jnp.clip(jnp.floor(x), 0, w - 2).astype(jnp.int32)
        y0 = jnp.clip(jnp.floor(y), 0, h - 2).astype(jnp.int32)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        i = y0 * w + x0
        flat = field.reshape(h * w, -1)
        taps = jnp.take(flat, jnp.stack([i, i + 1, i + w, i + w + 1], -1), axis=0, mode="clip")
        c00, c01, c10, c11 = taps[:, 0], taps[:, 1], taps[:, 2], taps[:, 3]
        return (1 - fy) * ((1 - fx) * c00 + fx * c01) + fy * ((1 - fx) * c10 + fx * c11)

    lib, one = body_of(G._sample_bilinear), body_of(one_gather)
    out = {"library (fori_loop)": lambda f, p: G.descend(g, f, p)}
    out["pallas (one kernel a path)"] = lambda f, p: G.descend(g, f, p, impl="pallas")
    for k in unrolls:
        out[f"unroll {k}"] = lambda f, p, k=k: lib(f, p, k)
    out["one gather"] = lambda f, p: one(f, p, 1)
    for k in unrolls:
        out[f"one gather, unroll {k}"] = lambda f, p, k=k: one(f, p, k)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", default="4,4096", help="paths per call, comma-separated")
    ap.add_argument("--unrolls", default="4,16,64", help="fori_loop unroll factors")
    ap.add_argument("--iters", type=int, default=256, help="band steps a call")
    ap.add_argument("--points", type=int, default=128, help="points a path")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--out", default="out/bench_descend.json")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import numpy as np

    from dippest_jax.diffusion.guidance import GuidanceConfig

    g = GuidanceConfig(scale=5.0, route=2.0, progress=30.0, progress_cap=1.0, iters=args.iters)
    rng = np.random.default_rng(0)
    field = jnp.asarray(rng.normal(size=(100, 100, 8)).astype(np.float32) * 0.01)
    unrolls = [int(v) for v in args.unrolls.split(",") if v]
    fns = variants(g, unrolls)
    device = jax.devices()[0].device_kind
    rows = []
    for b in (int(v) for v in args.batches.split(",")):
        line = np.linspace([5.0, 95.0], [95.0, 5.0], args.points, dtype=np.float32)
        p = jnp.asarray(line[None] + rng.normal(size=(b, args.points, 2)).astype(np.float32))
        ref = None
        for name, fn in fns.items():
            call = jax.jit(jax.vmap(fn, in_axes=(None, 0)))
            t0 = time.perf_counter()
            y = jax.block_until_ready(call(field, p))
            compile_s = time.perf_counter() - t0
            ref = y if ref is None else ref
            diff = float(jnp.max(jnp.abs(y - ref)))
            times = []
            for _ in range(args.reps):
                t0 = time.perf_counter()
                jax.block_until_ready(call(field, p))
                times.append(time.perf_counter() - t0)
            ms = 1e3 * statistics.median(times)
            rows.append(
                {
                    "variant": name,
                    "paths": b,
                    "ms_per_call": ms,
                    "ms_per_frame_10_steps": 10 * ms,
                    "max_abs_diff_px": diff,
                    "compile_s": compile_s,
                }
            )
            print(f"{device} paths {b:5d}  {name:28s} {ms:8.3f} ms a call  diff {diff:.1e}")
    info = {
        "device": device,
        "jax": jax.__version__,
        "date": datetime.date.today().isoformat(),
        "iters": args.iters,
        "points": args.points,
    }
    lines = [
        f"Card: {device}; jax {jax.__version__}; {info['date']}; {args.iters} band steps a call, "
        f"{args.points} points a path.",
        "",
        "| variant | paths | ms a call | ms a frame (10 calls) | max diff (px) |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['variant']} | {r['paths']} | {r['ms_per_call']:.3f} | "
            f"{r['ms_per_frame_10_steps']:.2f} | {r['max_abs_diff_px']:.1e} |"
        )
    print("\n" + "\n".join(lines))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"info": info, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
