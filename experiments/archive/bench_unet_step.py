"""One U-Net denoising step (the hoisted-FiLM call the sampler's loop makes) per way of computing
it: XLA's convolutions ("xla"), stacked-tap GEMMs ("matmul") and the fused Pallas kernels
("pallas", ``dippest_jax.model.fused``), for N paths of T points of the shipped checkpoint
(or, with ``--networks``, of randomly initialised U-Nets of other depths and widths: a step's
time does not depend on the weights' values).

Checks each against "xla" in float32 (max |eps difference|) and times it: the median of
synchronised repeats of a jitted loop of ``--inner`` steps, divided by ``--inner`` (so launch
overhead of the Python call is not counted). Prints a table and writes JSON.

    python experiments/bench_unet_step.py --paths 4 --horizons 32,64,128 --out out/unet_step.json
    python experiments/bench_unet_step.py --networks "64,128,256;64,128;256" --impls pallas
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from functools import partial
from pathlib import Path


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="default: the shipped checkpoint")
    p.add_argument("--paths", type=int, default=4, help="N paths per call (one problem's samples)")
    p.add_argument("--horizons", default="32,64,128")
    p.add_argument("--impls", default="xla,matmul,pallas")
    p.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    p.add_argument(
        "--pallas-variants",
        default="",
        help="extra pallas rows, comma-separated launch specs "
        "WARPS:CHUNK_ELEMS[:STAGES[:SPLIT[:PATHS[:MIN_TERMS[:FUSE]]]]] (fused.launch: "
        "fused.NUM_WARPS, CHUNK_ELEMS, NUM_STAGES, SPLIT_K, PATHS_PER_PROGRAM, SPLIT_MIN_TERMS, "
        "SPLIT_FUSE 0/1), e.g. 8:8192,4:2048:2:4,4:2048:2:8:1:256,4:2048:2:8:1:1024:1",
    )
    p.add_argument(
        "--networks",
        default="",
        help="U-Nets to time instead of the checkpoint's, ';'-separated down_dims, each "
        "optionally with /kK for the kernel size, e.g. '64,128,256;64,128;256/k9' (randomly "
        "initialised; the rest of the checkpoint's config kept)",
    )
    p.add_argument(
        "--count-only",
        action="store_true",
        help="do not time: only count the Pallas kernels of each fused row's sampler step "
        "(works without a GPU)",
    )
    p.add_argument("--inner", type=int, default=50, help="steps per timed call")
    p.add_argument("--reps", type=int, default=10)
    p.add_argument("--out", default="out/unet_step.json")
    p.add_argument("--report", nargs="+", help="print the table of these JSON files and stop")
    args = p.parse_args(argv)
    if args.report:
        runs = [json.loads(Path(f).read_text()) for f in args.report]
        print(report(runs[0]["info"], [r for run in runs for r in run["rows"]]))
        return
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    nets = [parse_network(v) for v in args.networks.split(";") if v.strip()] or [None]
    import jax

    from dippest_jax.model import init_params
    from dippest_jax.planning.planner import load_planner

    planner = load_planner(args.checkpoint)
    info = dict(device=jax.devices()[0].device_kind, jax=jax.__version__, paths=args.paths)
    rows = []
    for net in nets:
        cfg = planner.cfg.replace(compute_dtype=args.dtype)
        params = planner.params
        label = None
        if net is not None:
            dims, k = net
            cfg = cfg.replace(unet=dataclasses.replace(cfg.unet, down_dims=dims, kernel_size=k))
            init = partial(init_params, cfg, jax.random.key(0))
            if args.count_only:  # the values do not matter: zeros of the right shapes, at once
                zeros = lambda a: jax.numpy.zeros(a.shape, a.dtype)
                params = jax.tree.map(zeros, jax.eval_shape(init))
            else:  # one compiled program: eager init dispatches hundreds of small ops
                params = jax.jit(init)()
            label = f"{','.join(map(str, dims))}/k{k}"
        time_network(args, cfg, params, label, info, rows)
    print()
    print(report(info, rows))


def parse_network(spec: str) -> tuple[tuple[int, ...], int]:
    """'64,128' or '64,128/k9' -> (down_dims, kernel_size)."""
    dims, _, k = spec.strip().partition("/k")
    try:
        out = tuple(int(d) for d in dims.split(",")), int(k or 5)
    except ValueError:
        out = ((), 0)
    if not out[0] or min(out[0]) < 1 or out[1] < 1:
        raise SystemExit(
            f"--networks: expected down_dims like '64,128' or '64,128/k9', got {spec!r}"
        )
    return out


def time_network(args, cfg, params, label, info, rows) -> None:
    """Append the table's rows for one network (``label`` None: the checkpoint's) to ``rows``,
    writing ``args.out`` after each."""
    import jax
    import jax.numpy as jnp

    from dippest_jax.model import film_table, fused, predict_noise_from_film

    n = args.paths
    ts = jnp.arange(args.inner, dtype=jnp.int32) % 100
    cond = jax.random.normal(jax.random.key(1), (1, cfg.unet.global_cond_dim))
    film = film_table(cfg, params, ts, jnp.broadcast_to(cond, (args.inner, cond.shape[1])))
    fp = fused.prepare_params(params["unet"])
    for t in [int(v) for v in args.horizons.split(",")]:
        x0 = jax.random.normal(jax.random.key(t), (n, t, 2))

        def one(impl, x, i):
            if impl == "pallas":
                return fused.unet_eps(cfg.unet, fp, x, film, i[None], dtype=jnp.dtype(args.dtype))
            f = {k: jnp.broadcast_to(v[i], (n, v.shape[1])) for k, v in film.items()}
            return predict_noise_from_film(cfg, params, x, f, impl, "xla", False)

        ref = None
        variants = [(name, None) for name in args.impls.split(",")]
        variants += [("pallas", v) for v in args.pallas_variants.split(",") if v]
        for impl, variant in variants:
            name = impl if not variant else f"pallas {variant}"
            kernels = None
            if impl == "pallas":
                with fused.launch(variant):
                    kernels = fused_kernels(cfg, fp, film, t, n, jnp.dtype(args.dtype))
            base = dict(network=label, impl=name, dtype=args.dtype, horizon=t, paths=n)
            base["kernels"] = kernels
            if args.count_only:
                if kernels is not None:
                    rows.append(base)
                    print(f"T={t:4d} {label or 'checkpoint'} {name}: {kernels} kernels / step")
                continue
            try:  # a variant Triton cannot launch (e.g. too much shared memory) is a row too
                with fused.launch(variant):  # the knobs are read while tracing: compile inside
                    single = jax.jit(lambda x, i, impl=impl: one(impl, x, i))
                    eps = single(x0, jnp.int32(0))

                    def loop(x, impl=impl):
                        body = lambda i, x: x + 1e-3 * one(impl, x, i)
                        return jax.lax.fori_loop(0, args.inner, body, x)

                    t0 = time.perf_counter()
                    compiled = jax.jit(loop).lower(x0).compile()
                    t_compile = time.perf_counter() - t0
                if ref is None:
                    ref = eps
                diff = float(jnp.max(jnp.abs(eps - ref)))
                jax.block_until_ready(compiled(x0))
                times = []
                for _ in range(args.reps):
                    t0 = time.perf_counter()
                    jax.block_until_ready(compiled(x0))
                    times.append(time.perf_counter() - t0)
                med = sorted(times)[len(times) // 2] / args.inner
            except Exception as e:  # noqa: BLE001
                msg = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
                rows.append(dict(base, error=msg))
                print(f"{info['device']} T={t:4d} {name}: failed: {msg}", flush=True)
                continue
            row = dict(
                base,
                us_per_step=med * 1e6,
                max_abs_diff_vs_first=diff,
                max_abs_eps=float(jnp.max(jnp.abs(ref))),
                compile_s=t_compile,
            )
            rows.append(row)
            print(
                f"{info['device']} T={t:4d} {name:7s}: {med * 1e6:8.1f} us/step  "
                f"max|diff| {diff:.2e}  compile {t_compile:.1f} s",
                flush=True,
            )
            write(args.out, info, rows)
    if args.count_only:
        write(args.out, info, rows)


def write(path, info, rows) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps({"info": info, "rows": rows}, indent=1))


def fused_kernels(cfg, fp, film, t: int, n: int, dtype) -> int:
    """Pallas kernels that one step of the sampler's fused loop launches
    (``fused.denoise_step``: the U-Net, then the tail kernel) for n paths of t points, counted
    in its jaxpr under the launch knobs in force (no GPU needed)."""
    import jax
    import jax.numpy as jnp

    from dippest_jax.model import fused

    xb = fused.to_layout(jnp.zeros((n, t, cfg.unet.input_dim)), fused.IN_PAD)
    coef = jnp.zeros((1, 8), jnp.float32)
    pins = jnp.zeros((n, 2, fused.IN_PAD), jnp.float32)
    s_idx = jnp.zeros((1,), jnp.int32)

    def step(xb):
        return fused.denoise_step(
            cfg.unet, fp, xb, t, film, s_idx, coef, pins, dtype=dtype, interpret=False
        )

    def count(jaxpr) -> int:
        total = 0
        for eqn in jaxpr.eqns:
            if eqn.primitive.name == "pallas_call":
                total += 1
                continue
            for v in eqn.params.values():
                for sub in v if isinstance(v, (list, tuple)) else (v,):
                    inner = getattr(sub, "jaxpr", sub)
                    if hasattr(inner, "eqns"):
                        total += count(inner)
        return total

    return count(jax.make_jaxpr(step)(xb).jaxpr)


def report(info, rows) -> str:
    nets = any(r.get("network") for r in rows)
    what = "the shipped checkpoint's network"
    if nets:
        what = "the network given (down_dims/kernel size; randomly initialised)"
    lines = [
        f"Card: {info['device']}; jax {info['jax']}. One U-Net denoising step for "
        f"{info['paths']} paths ({what}); max |diff| against the first implementation listed "
        "for that network.",
        "",
        ("| network " if nets else "") + "| implementation | dtype | T | kernels / step "
        "| us / step | max abs diff | compile s |",
        ("|---" if nets else "") + "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        head = (f"| {r.get('network') or 'checkpoint'} " if nets else "") + (
            f"| {r['impl']} | {r['dtype']} | {r['horizon']} | {r.get('kernels') or '-'} "
        )
        if "error" in r:
            lines.append(head + f"| failed: {r['error']} | - | - |")
            continue
        if "us_per_step" not in r:
            lines.append(head + "| - | - | - |")
            continue
        lines.append(
            head + f"| {r['us_per_step']:.1f} | {r['max_abs_diff_vs_first']:.1e} | "
            f"{r['compile_s']:.1f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
