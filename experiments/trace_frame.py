"""Where one DiPPeST frame's time goes: a profiler trace of the one-environment frame, summed by
kernel.

    python experiments/trace_frame.py --scheduler ddim5 --out out/trace_frame.json

Builds the frame as ``experiments/bench_local.py --envs 1`` does (the default local network,
unguided unless ``--guidance``), compiles it, times ``--reps`` synchronised calls, then runs
``--reps`` more inside ``jax.profiler.trace`` and reads the Perfetto trace it writes. On a GPU
it reports, a frame: the wall time, the time some kernel ran on the device (the union of the
kernels' intervals: busy), the idle rest, the number of kernels and of device-to-host copies,
and the kernels by total time; a busy time well under the wall time means the frame waits on
launches and host round trips (a loop's trip count read back, say), not on the device's
arithmetic. It also times a call of a tiny program taking the frame's arguments (the host's
dispatch of that many buffers). Off a GPU the same table lists the host's events. The trace
folder stays beside the JSON (``--trace-dir``) for Perfetto (ui.perfetto.dev); ``--keep-all``
keeps the profiler's other files (its XPlane, for TensorBoard) too.
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import json
import os
import time
from collections import defaultdict
from pathlib import Path

from bench_local import frames
from common import add_exec_args, exec_config, median_time, parse_method, run_info

from dippest_jax.cli._args import frame_guidance_spec


def read_trace(trace_dir: str | Path) -> list[dict]:
    """The newest ``perfetto_trace.json.gz`` under ``trace_dir`` -> its complete events, each
    with its process name as "process" (``/device:GPU:0``, ``/host:CPU``, ...)."""
    found = sorted(Path(trace_dir).rglob("perfetto_trace.json.gz"), key=os.path.getmtime)
    if not found:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {trace_dir}")
    data = json.loads(gzip.decompress(found[-1].read_bytes()))
    events = data["traceEvents"] if isinstance(data, dict) else data
    names = {
        e["pid"]: e["args"]["name"]
        for e in events
        if e.get("ph") == "M" and e.get("name") == "process_name"
    }
    return [
        dict(e, process=names.get(e.get("pid"), "?"))
        for e in events
        if e.get("ph") == "X" and "dur" in e
    ]


def busy_us(events: list[dict]) -> float:
    """The union of the events' intervals, us (overlapping kernels counted once)."""
    spans = sorted((e["ts"], e["ts"] + e["dur"]) for e in events)
    total, end = 0.0, float("-inf")
    for a, b in spans:
        if b <= end:
            continue
        total += b - max(a, end)
        end = b
    return total


def summarise(events: list[dict], frames_run: int, top: int = 25) -> dict:
    """The trace's events -> per frame: busy and event counts on the device (or, with no device
    events, the host), and the ``top`` event names by total time."""
    dev = [e for e in events if e["process"].startswith("/device:")]
    on = dev or [  # the host's runtime events, not the Python calls around them
        e for e in events if e["process"].startswith("/host:") and not e["name"].startswith("$")
    ]
    by = defaultdict(lambda: [0, 0.0])
    for e in on:
        by[e["name"]][0] += 1
        by[e["name"]][1] += e["dur"]
    rows = sorted(by.items(), key=lambda kv: -kv[1][1])[:top]
    copies = [e for e in dev if "memcpy" in e["name"].lower() or "copy" in e["name"].lower()]
    return dict(
        where="device" if dev else "host",
        busy_ms_per_frame=busy_us(on) / frames_run / 1e3,
        events_per_frame=len(on) / frames_run,
        copies_per_frame=len(copies) / frames_run,
        top=[
            dict(name=n, calls_per_frame=c / frames_run, ms_per_frame=t / frames_run / 1e3)
            for n, (c, t) in rows
        ],
    )


def report(info: dict, res: dict) -> str:
    lines = [
        f"Card: {info['device']}; jax {info['jax']}; {info['date']}; {info.get('checkpoint')}, "
        f"{info.get('scheduler')}, one environment",
        "",
        f"frame: {res['frame_ms']:.3f} ms wall; {res['where']} busy "
        f"{res['busy_ms_per_frame']:.3f} ms ({100 * res['busy_ms_per_frame'] / res['frame_ms']:.0f}"
        f" %); {res['events_per_frame']:.0f} {res['where']} events and "
        f"{res['copies_per_frame']:.0f} copies a frame",
    ]
    if "dispatch_ms" in res:
        lines.append(
            f"a call of a tiny program with the frame's {res['arg_buffers']} argument buffers: "
            f"{res['dispatch_ms']:.3f} ms (the host's dispatch)"
        )
    lines += [
        "",
        "| event | calls a frame | ms a frame |",
        "|---|---:|---:|",
    ]
    for r in res["top"]:
        name = r["name"] if len(r["name"]) <= 70 else r["name"][:67] + "..."
        lines.append(f"| `{name}` | {r['calls_per_frame']:.1f} | {r['ms_per_frame']:.4f} |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="checkpoint (default: DiPPeST's local)")
    p.add_argument("--scheduler", default="ddim5", help="step rule and count, e.g. ddim5")
    p.add_argument("--reps", type=int, default=20, help="frames timed, and frames traced")
    p.add_argument(
        "--guidance",
        type=frame_guidance_spec,
        default=0.0,
        help="the frame's guidance as bench_local.py takes it (default 0: off)",
    )
    p.add_argument("--top", type=int, default=25, help="events listed")
    p.add_argument("--out", default="out/trace_frame.json", help="JSON of the run")
    p.add_argument("--trace-dir", help="the profiler's folder (default: beside --out)")
    p.add_argument(
        "--keep-all",
        action="store_true",
        help="keep all the profiler's files (default: only perfetto_trace.json.gz)",
    )
    p.add_argument("--report", help="print the table of this JSON file and stop")
    add_exec_args(p)
    args = p.parse_args(argv)
    if args.report:
        run = json.loads(Path(args.report).read_text())
        print(report(run["info"], run["result"]))
        return
    method = parse_method(args.scheduler)
    if method is None:
        p.error(f"--scheduler: unknown {args.scheduler!r}; expected e.g. ddim5")
    if args.reps < 1:
        p.error(f"--reps: expected >= 1, got {args.reps}")
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    ex = exec_config(args)

    import jax
    import jax.numpy as jnp

    from dippest_jax.planning.dippest import DiPPeSTConfig, batch_exec, frame_guidance, init, step
    from dippest_jax.planning.planner import DEFAULT_LOCAL_CHECKPOINT, load_planner

    planner = load_planner(args.checkpoint or DEFAULT_LOCAL_CHECKPOINT)
    kind, steps = method
    cfg = DiPPeSTConfig(
        model=planner.cfg,
        scheduler=kind,
        steps=steps,
        guidance=frame_guidance(planner.guidance, args.guidance),
        schedule=planner.schedule,
        exec=ex,
    )
    cfg = dataclasses.replace(cfg, exec=batch_exec(cfg, 1, cfg.horizon_buckets))
    first, nxt, goals = frames(1)
    st = jax.jit(lambda prm, fr, g, k: init(cfg, prm, fr, cfg.current, g, k))(
        planner.params, jnp.asarray(first[0]), jnp.asarray(goals[0]), jax.random.key(0)
    )
    fn = (
        jax.jit(lambda prm, st, fr: step(cfg, prm, st, fr))
        .lower(planner.params, st, jnp.asarray(nxt[0]))
        .compile()
    )
    a = (planner.params, st, jnp.asarray(nxt[0]))
    frame_s = median_time(lambda: fn(*a), args.reps)
    # the host's cost of a call with the frame's arguments (the network's parameters, the state,
    # the frame: one buffer each to hand over) and one tiny output: the part of the wall time
    # that is dispatch, not the frame's kernels
    noop = jax.jit(lambda prm, st, fr: fr[0, 0, 0]).lower(*a).compile()
    dispatch_s = median_time(lambda: noop(*a), max(args.reps, 200))
    n_args = len(jax.tree.leaves(a))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    trace_dir = Path(args.trace_dir or out.with_suffix("")).resolve()
    print(f"frame {frame_s * 1e3:.3f} ms; tracing {args.reps} frames -> {trace_dir}", flush=True)
    t0 = time.perf_counter()
    with jax.profiler.trace(str(trace_dir), create_perfetto_trace=True):
        for _ in range(args.reps):
            jax.block_until_ready(fn(*a))
    print(f"traced in {time.perf_counter() - t0:.2f} s; reading the trace", flush=True)
    res = summarise(read_trace(trace_dir), args.reps, args.top)
    if not args.keep_all:  # the Perfetto trace stays; the profiler's other copies go
        for f in trace_dir.rglob("*"):
            if f.is_file() and f.name != "perfetto_trace.json.gz":
                f.unlink()
    res["frame_ms"] = frame_s * 1e3
    res["dispatch_ms"] = dispatch_s * 1e3
    res["arg_buffers"] = n_args
    info = run_info(planner.source, scheduler=args.scheduler, exec=dataclasses.asdict(cfg.exec))
    out.write_text(json.dumps({"info": info, "result": res}, indent=1, default=str))
    print(report(info, res))


if __name__ == "__main__":
    main()
