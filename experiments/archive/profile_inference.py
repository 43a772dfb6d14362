"""Where does a batch-1 planning call spend its time? A kernel-level profile of one call.

    python experiments/profile_inference.py --config dipper --scheduler ddpm100 --batch 1 \
        --out out/profile.json
    python experiments/profile_inference.py --frame --scheduler ddim10 --out out/frame.json

``--frame`` profiles one-environment DiPPeST frames instead (``jax.jit(step)`` with the shipped
checkpoint on bench_local.py's frames; ``--lk-impl``, ``--conv-impl``, ``--encoder-conv-impl``
as there), and lists the longest idle gaps between kernels with the kernels on either side:
where the GPU waits for the host (a while loop's stop test, a conditional's branch index).

Traces ``--calls`` warm planning calls with ``jax.profiler`` (Perfetto trace), then reads the
device events back: kernels per call and per denoising step, GPU busy time against wall time
(the difference is launch gaps: time the GPU sits idle between kernels), and the kernels that
take the most time. Prints a table and writes JSON. Used for the gap analysis in
docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments.bench_inference import CONFIGS, HORIZON, SCHEDULERS, _problem  # noqa: E402


def _device_events(trace_dir: Path) -> tuple[list[dict], list[str]]:
    files = sorted(trace_dir.rglob("*.trace.json.gz")) or sorted(trace_dir.rglob("*.json.gz"))
    if not files:
        return [], []
    data = json.loads(gzip.open(files[-1]).read())
    events = data["traceEvents"] if isinstance(data, dict) else data
    names = {
        e["pid"]: e.get("args", {}).get("name", "")
        for e in events
        if e.get("ph") == "M" and e.get("name") == "process_name"
    }
    dev_pids = {p for p, n in names.items() if "GPU" in n or "gpu" in n or "TPU" in n}
    threads = {
        (e["pid"], e["tid"]): e.get("args", {}).get("name", "")
        for e in events
        if e.get("ph") == "M" and e.get("name") == "thread_name" and e.get("pid") in dev_pids
    }
    kern = [e for e in events if e.get("ph") == "X" and e.get("pid") in dev_pids]
    # a device may also carry op-level lines ("XLA Ops", "XLA Modules") over the same time as
    # its kernels: keep the CUDA streams' events only, where the trace names them
    streams = {k for k, n in threads.items() if "Stream" in n}
    if streams:
        kern = [e for e in kern if (e["pid"], e["tid"]) in streams]
    lines = sorted({f"{names.get(p, p)} / {n}" for (p, _), n in threads.items()})
    return kern, sorted(set(names.values())) + lines


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", default="dipper", choices=sorted(CONFIGS))
    p.add_argument("--scheduler", default="ddpm100", choices=sorted(SCHEDULERS))
    p.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--calls", type=int, default=3)
    p.add_argument("--conv-impl", default="auto", choices=("auto", "xla", "matmul", "pallas"))
    p.add_argument("--frame", action="store_true", help="profile a 1-env DiPPeST frame")
    p.add_argument("--lk-impl", default="auto", choices=("auto", "jax", "pallas"))
    p.add_argument("--encoder-conv-impl", default="auto", choices=("auto", "xla", "matmul"))
    p.add_argument("--gaps", type=int, default=12, help="idle gaps listed (--frame)")
    p.add_argument("--upsample-impl", default="xla", choices=("xla", "matmul"))
    p.add_argument("--fast-norm", action="store_true")
    p.add_argument("--no-hoist-film", action="store_true")
    p.add_argument("--top", type=int, default=15)
    p.add_argument("--out", default="out/profile_inference.json")
    args = p.parse_args(argv)
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

    import jax
    import numpy as np

    kind, steps = SCHEDULERS[args.scheduler]
    if args.frame:
        fn, fargs = _frame_call(args, kind, steps)
    else:
        fn, fargs = _plan_call(args, kind, steps)
    for _ in range(3):
        jax.block_until_ready(fn(*fargs))
    with tempfile.TemporaryDirectory() as td:
        walls = []
        with jax.profiler.trace(td, create_perfetto_trace=True):
            for _ in range(args.calls):
                t0 = time.perf_counter()
                jax.block_until_ready(fn(*fargs))
                walls.append(time.perf_counter() - t0)
        kern, procs = _device_events(Path(td))
    wall_ms = 1e3 * sum(walls) / len(walls)
    out = {
        "device": jax.devices()[0].device_kind,
        "jax": jax.__version__,
        "config": "dippest frame, checkpoints/dipper_bw" if args.frame else args.config,
        "scheduler": args.scheduler,
        "dtype": args.dtype,
        "batch": args.batch,
        "variant": {
            "hoist_film": not args.no_hoist_film,
            "conv_impl": args.conv_impl,
            "upsample_impl": args.upsample_impl,
            "fast_norm": args.fast_norm,
            **(
                {"lk_impl": args.lk_impl, "encoder_conv_impl": args.encoder_conv_impl}
                if args.frame
                else {}
            ),
        },
        "wall_ms_per_call": wall_ms,
        "trace_processes": procs,
    }
    if not kern:
        print(f"no device events in the trace (processes: {procs}); wall {wall_ms:.2f} ms/call")
    else:
        # one stream may hold overlapping events (e.g. a graph and its kernels): count busy time
        # as the union of intervals.
        iv = sorted((e["ts"], e["ts"] + e.get("dur", 0)) for e in kern)
        busy, cur_s, cur_e = 0.0, iv[0][0], iv[0][1]
        for a, b in iv[1:]:
            if a > cur_e:
                busy += cur_e - cur_s
                cur_s, cur_e = a, b
            else:
                cur_e = max(cur_e, b)
        busy += cur_e - cur_s
        n_calls = args.calls
        per_name = collections.defaultdict(lambda: [0, 0.0])
        for e in kern:
            per_name[e["name"]][0] += 1
            per_name[e["name"]][1] += e.get("dur", 0)
        top = sorted(per_name.items(), key=lambda kv: -kv[1][1])[: args.top]
        durs = np.array([e.get("dur", 0) for e in kern])
        gaps = _gaps(kern, n_calls, args.gaps)
        out.update(
            kernels_per_call=len(kern) / n_calls,
            kernels_per_step=len(kern) / n_calls / steps,
            gpu_busy_ms_per_call=busy / 1e3 / n_calls,
            gpu_busy_fraction=busy / 1e3 / n_calls / wall_ms,
            median_kernel_us=float(np.median(durs)),
            top_kernels=[
                dict(name=n[:120], count=c / n_calls, total_ms=t / 1e3 / n_calls)
                for n, (c, t) in top
            ],
            idle_gaps=gaps,
        )
        print(
            f"{out['device']}: {args.config} {args.scheduler} {args.dtype} B={args.batch}: "
            f"wall {wall_ms:.2f} ms/call, GPU busy {out['gpu_busy_ms_per_call']:.2f} ms "
            f"({100 * out['gpu_busy_fraction']:.0f} %), {out['kernels_per_call']:.0f} kernels/call "
            f"({out['kernels_per_step']:.1f} per step), "
            f"median kernel {out['median_kernel_us']:.1f} us"
        )
        print(f"{'kernel':80s} {'per call':>9s} {'ms/call':>9s}")
        for k in out["top_kernels"]:
            print(f"{k['name'][:80]:80s} {k['count']:9.1f} {k['total_ms']:9.3f}")
        print(f"idle gaps within a call, longest first ({'gap us':>7s}: before -> after):")
        for g in gaps:
            print(f"  {g['us']:7.1f}: {g['before'][:60]} -> {g['after'][:60]}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))


def _plan_call(args, kind, steps):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from dippest_jax import model as M
    from dippest_jax.diffusion.sampler import SamplerConfig, make_sample_fn

    cfg = M.make_config(**CONFIGS[args.config], compute_dtype=args.dtype)
    params = M.init_params(cfg, jax.random.key(0))
    scfg = SamplerConfig(
        kind,
        steps=steps,
        horizon=HORIZON,
        hoist_film=not args.no_hoist_film,
        conv_impl=args.conv_impl,
        upsample_impl=args.upsample_impl,
        fast_norm=args.fast_norm,
    )
    fn = make_sample_fn(cfg, scfg)
    img, s, g = (jnp.asarray(x) for x in _problem(np, args.batch))
    keys = jax.random.split(jax.random.key(0), args.batch)
    return fn, (params, img, s, g, keys)


def _frame_call(args, kind, steps):
    """jax.jit(step) of one environment on bench_local.py's first frame pair."""
    import jax
    import jax.numpy as jnp

    from dippest_jax.planning.dippest import DiPPeSTConfig, init, step
    from dippest_jax.planning.lk import LKConfig
    from dippest_jax.planning.planner import load_planner
    from experiments.bench_local import frames

    planner = load_planner(None)
    cfg = DiPPeSTConfig(
        model=planner.cfg.replace(compute_dtype=args.dtype),
        lk=LKConfig(impl=args.lk_impl),
        scheduler=kind,
        steps=steps,
        conv_impl=args.conv_impl,
        upsample_impl=args.upsample_impl,
        fast_norm=args.fast_norm,
        encoder_conv_impl=args.encoder_conv_impl,
    )
    first, nxt, goals = frames(1)
    st = jax.jit(lambda p, f, s, g, k: init(cfg, p, f, s, g, k))(
        planner.params, jnp.asarray(first[0]), cfg.current, jnp.asarray(goals[0]), jax.random.key(0)
    )
    fn = jax.jit(lambda p, s, f: step(cfg, p, s, f))
    return fn, (planner.params, st, jnp.asarray(nxt[0]))


def _gaps(kern, n_calls: int, top: int) -> list:
    """The longest idle stretches between consecutive kernels of a call (gaps longer than a
    quarter of the median call's span are the host time between calls and are skipped)."""
    ev = sorted(kern, key=lambda e: e["ts"])
    out = []
    end, prev = ev[0]["ts"] + ev[0].get("dur", 0), ev[0]
    for e in ev[1:]:
        gap = e["ts"] - end
        if gap > 0:
            out.append(dict(us=gap, before=prev["name"], after=e["name"]))
        if e["ts"] + e.get("dur", 0) > end:
            end, prev = e["ts"] + e.get("dur", 0), e
    span = (end - ev[0]["ts"]) / max(n_calls, 1)
    out = [g for g in out if g["us"] < span / 4]
    return sorted(out, key=lambda g: -g["us"])[:top]


if __name__ == "__main__":
    main()
