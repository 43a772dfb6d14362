"""DiPPeST local-planner benchmark: one full frame (LK tracking + waypoint selection + ROI + local
goal + DiPPeR sampling of R + 1 candidates + validity) for 1 and for many environments.

    python experiments/bench_local.py --envs 1,64,1024,4096 --schedulers ddim10,ddpm100 \
        --out out/bench_local.json

Uses a shipped checkpoint (``--checkpoint``, default ``checkpoints/dipper_bw``;
``checkpoints/dipper_fast``, one U-Net level, is the one that meets the 1-env targets on an H100)
and the default ``DiPPeSTConfig`` (100x100 frames, horizon buckets (32, 64, 128), R = 3, so 4
candidates per frame). Frames: colourised held-out maps from the project's generator, the next
frame shifted one pixel (a robot moving forwards). One environment runs ``jax.jit(step)`` (only
its own bucket is sampled); a batch runs ``make_batched`` (vmapped, every bucket sampled, see
``dippest_jax.planning.dippest``). Times: compile separately, then the median of repeats of one
synchronised call. The paper's anchor is 0.42 s per frame on an RTX 3090.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PAPER_S_PER_FRAME = 0.42
SCHEDULERS = {"ddim10": ("ddim", 10), "ddpm100": ("ddpm", 100), "ddim5": ("ddim", 5)}
TARGETS_MS = {("ddpm100", 1): 10.0, ("ddim10", 1): 2.0, ("ddim10", 1024): 100.0}


def frames(n: int, seed: int = 1000000):
    """(first, next) frames [n, 100, 100, 3] uint8 and goal pixels [n, 2] (held-out maps,
    colourised; at most 256 distinct maps, repeated)."""
    import jax
    import numpy as np

    from dippest_jax.training.data.colour import colourise
    from dippest_jax.training.data.dataset import make_problems

    m = min(n, 256)
    probs = make_problems(seed, m)
    keys = jax.random.split(jax.random.key(seed), m)
    imgs = np.asarray(jax.vmap(colourise)(probs["free"], keys))
    imgs = (imgs * 255).round().astype(np.uint8)
    idx = np.arange(n) % m
    first = imgs[idx]
    nxt = np.roll(first, 1, axis=1)  # the scene moves one pixel towards the robot
    return first, nxt, probs["goal"][idx]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", default="1,64,1024,4096")
    p.add_argument("--schedulers", default="ddim10,ddpm100")
    p.add_argument("--checkpoint", default=None, help="default: the shipped checkpoint")
    p.add_argument("--reps", type=int, default=20, help="at most this many timed repeats")
    p.add_argument("--budget", type=float, default=300.0, help="seconds before no new case starts")
    p.add_argument(
        "--batch-horizon",
        default="own",
        choices=("own", "max"),
        help="batched step: each env its own bucket (every bucket computed) or the batch's max",
    )
    p.add_argument(
        "--dtype",
        default="float32",
        choices=("float32", "bfloat16"),
        help="network compute dtype (weights stay float32)",
    )
    p.add_argument(
        "--conv-impl",
        default="auto",
        choices=("auto", "xla", "matmul", "pallas"),
        help="the sampler's 1-D convolutions (auto: the sampler's pick for the batch's size; "
        "pallas: the whole denoising step in fused Pallas kernels, GPU)",
    )
    p.add_argument(
        "--lk-loop",
        default="while",
        choices=("while", "fixed"),
        help="LKConfig.loop: how the tracker's Newton iterations run (same result; --lk-impl jax)",
    )
    p.add_argument(
        "--lk-impl",
        default="auto",
        choices=("auto", "jax", "pallas"),
        help="LKConfig.impl: the tracker in XLA (jax) or as one Pallas kernel (pallas, GPU; "
        "the same result up to float summation order; auto: pallas on a GPU)",
    )
    p.add_argument(
        "--upsample-impl",
        default="xla",
        choices=("xla", "matmul"),
        help="the U-Net's transposed convolutions (SamplerConfig.upsample_impl; same result)",
    )
    p.add_argument(
        "--encoder-conv-impl",
        default="auto",
        choices=("auto", "xla", "matmul"),
        help="the image encoder's 2-D convolutions (DiPPeSTConfig.encoder_conv_impl; xla: "
        "cuDNN on GPU, matmul: one GEMM each, auto: matmul on a GPU for one environment; same "
        "result up to rounding)",
    )
    p.add_argument(
        "--fast-norm",
        action="store_true",
        help="one-pass GroupNorm variance in the U-Net and the encoder (DiPPeSTConfig.fast_norm; "
        "same result up to rounding)",
    )
    p.add_argument(
        "--unroll",
        type=int,
        default=1,
        help="lax.scan unroll over denoising steps (SamplerConfig.unroll; same result)",
    )
    p.add_argument(
        "--fused-launch",
        default="",
        help="the fused step's launch knobs, W:C[:S[:SPLIT[:PATHS[:MIN_TERMS[:FUSE]]]]] "
        "(dippest_jax.model.fused.launch; conv pallas only; same result up to rounding)",
    )
    p.add_argument(
        "--no-fused-tail",
        action="store_true",
        help="the fused loop's update in XLA kernels around each U-Net call instead of one kernel "
        "a step (dippest_jax.model.fused.FUSED_TAIL = False; the default since session 12; conv "
        "pallas only; same result up to rounding)",
    )
    p.add_argument(
        "--guidance",
        type=float,
        default=0.0,
        help="obstacle-cost guidance scale of every candidate (DiPPeSTConfig.guidance; 0 = off)",
    )
    p.add_argument(
        "--breakdown",
        action="store_true",
        help="1 env: also time the frame's parts alone (LK tracking with its pyramid, image "
        "encoder, everything before sampling)",
    )
    p.add_argument("--out", default="out/bench_local.json")
    p.add_argument("--report", nargs="+", help="print the table of these JSON files and stop")
    args = p.parse_args(argv)
    if args.report:
        runs = [json.loads(Path(f).read_text()) for f in args.report]
        print(report(runs[0]["info"], [r for run in runs for r in run["rows"]]))
        parts = [p for run in runs for p in _with_conv(run)]
        if parts:
            print()
            print(parts_report(parts))
        return
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

    import jax
    import jax.numpy as jnp

    from dippest_jax.diffusion.guidance import GuidanceConfig
    from dippest_jax.model import fused
    from dippest_jax.planning.dippest import (
        DiPPeSTConfig,
        batch_conv_impl,
        init,
        make_batched,
        resolve_encoder_conv_impl,
        step,
    )
    from dippest_jax.planning.lk import LKConfig, resolve_impl
    from dippest_jax.planning.planner import load_planner

    with fused.launch(args.fused_launch):  # a bad spec fails here, before any work
        pass
    fused.FUSED_TAIL = not args.no_fused_tail
    planner = load_planner(args.checkpoint)
    mcfg, params = planner.cfg, planner.params
    dev = jax.devices()[0]
    src = Path(planner.source).resolve()
    root = Path(__file__).resolve().parents[1]
    src = src.relative_to(root) if src.is_relative_to(root) else src
    info = dict(device=dev.device_kind, jax=jax.__version__, checkpoint=str(src))
    rows, parts = [], []
    t_start = time.perf_counter()
    envs = [int(v) for v in args.envs.split(",")]
    first_all, next_all, goals_all = frames(max(envs))
    for sname in args.schedulers.split(","):
        kind, steps = SCHEDULERS[sname]
        cfg = DiPPeSTConfig(
            model=mcfg.replace(compute_dtype=args.dtype),
            lk=LKConfig(loop=args.lk_loop, impl=args.lk_impl),
            scheduler=kind,
            steps=steps,
            batch_horizon=args.batch_horizon,
            conv_impl=args.conv_impl,
            upsample_impl=args.upsample_impl,
            fast_norm=args.fast_norm,
            unroll=args.unroll,
            encoder_conv_impl=args.encoder_conv_impl,
            guidance=GuidanceConfig(scale=args.guidance),
        )
        init_b, step_b = make_batched(cfg)
        step_1 = jax.jit(lambda prm, st, fr, cfg=cfg: step(cfg, prm, st, fr))
        init_1 = jax.jit(lambda prm, fr, s, g, k, cfg=cfg: init(cfg, prm, fr, s, g, k))
        for n in envs:
            if time.perf_counter() - t_start > args.budget:
                print("budget reached; stopping", flush=True)
                break
            f0, f1 = jnp.asarray(first_all[:n]), jnp.asarray(next_all[:n])
            goals = jnp.asarray(goals_all[:n])
            starts = jnp.broadcast_to(cfg.current, goals.shape)
            keys = jax.random.split(jax.random.key(0), n)
            if n == 1:
                st = init_1(params, f0[0], starts[0], goals[0], keys[0])
                fn, a = step_1, (params, st, f1[0])
            else:
                st = init_b(params, f0, starts, goals, keys)
                fn, a = step_b, (params, st, f1)
            jax.block_until_ready(st)
            t0 = time.perf_counter()
            with fused.launch(args.fused_launch):  # read while tracing
                compiled = fn.lower(*a).compile()
            t_compile = time.perf_counter() - t0
            try:  # the compiled program's scratch memory (what XLA planned, per call)
                temp_gib = compiled.memory_analysis().temp_size_in_bytes / 2**30
            except Exception:  # not every backend reports it
                temp_gib = None
            med, ts = _median_time(compiled, a, args.reps)
            target = TARGETS_MS.get((sname, n))
            row = dict(
                scheduler=sname,
                lk_loop=args.lk_loop,
                lk_impl=resolve_impl(args.lk_impl),
                encoder_conv_impl=resolve_encoder_conv_impl(args.encoder_conv_impl, n),
                guidance=args.guidance,
                knobs=_knobs(args),
                xla_flags=os.environ.get("XLA_FLAGS", ""),
                batch_horizon=args.batch_horizon,
                dtype=args.dtype,
                conv_impl=batch_conv_impl(cfg, n, cfg.horizon_buckets),
                temp_gib=temp_gib,
                envs=n,
                ms_per_frame=med * 1e3,
                env_frames_per_s=n / med,
                compile_s=t_compile,
                speedup_vs_paper_per_env=PAPER_S_PER_FRAME * n / med,
                target_ms=target,
                reps=len(ts),
            )
            rows.append(row)
            print(
                f"{dev.device_kind} {sname:7s} envs={n:5d}: {med * 1e3:9.2f} ms/frame "
                f"{n / med:10.0f} env-frames/s  compile {t_compile:5.1f} s"
                + (f"  target {target:.0f} ms" if target else ""),
                flush=True,
            )
            if args.breakdown and n == 1:
                for part, ms in _breakdown(cfg, params, a[1], a[2], args.reps).items():
                    parts.append(
                        dict(
                            scheduler=sname,
                            dtype=args.dtype,
                            lk_loop=args.lk_loop,
                            lk_impl=row["lk_impl"],
                            conv_impl=row["conv_impl"],
                            knobs=row["knobs"],
                            encoder_conv_impl=row["encoder_conv_impl"],
                            part=part,
                            ms=ms,
                            frame_ms=med * 1e3,
                        )
                    )
                    print(f"  {part}: {ms:.3f} ms of {med * 1e3:.3f}", flush=True)
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            out = {"info": info, "rows": rows, **({"parts": parts} if parts else {})}
            Path(args.out).write_text(json.dumps(out, indent=1))
    print()
    print(report(info, rows))
    if parts:
        print()
        print(parts_report(parts))


def _knobs(args) -> str:
    """The sampler speed knobs away from their defaults, as the report names them ('' if none)."""
    on = []
    if args.upsample_impl != "xla":
        on.append(f"upsample {args.upsample_impl}")
    if args.fast_norm:
        on.append("fast norm")
    if args.unroll != 1:
        on.append(f"unroll {args.unroll}")
    if args.fused_launch:
        on.append(f"launch {args.fused_launch}")
    if args.no_fused_tail:  # rows before session 12 named the tail kernel "fused tail"
        on.append("no fused tail")
    return ", ".join(on)


def _breakdown(cfg, params, st, fr, reps: int) -> dict:
    """The one-environment frame's parts, each jitted and timed alone -> {part: ms}."""
    import jax
    import jax.numpy as jnp

    from dippest_jax.planning import dippest as dp
    from dippest_jax.planning.lk import build_pyramid, to_gray, track

    pts = jnp.concatenate([st.waypoints, st.goal[None]])
    nxt = jax.jit(lambda fr: build_pyramid(cfg.lk, to_gray(fr)))(fr)
    fns = {
        "LK tracking + pyramid": (
            lambda st, fr: track(cfg.lk, st.prev_pyr, build_pyramid(cfg.lk, to_gray(fr)), pts),
            fr,
        ),
        "of it: LK tracking (pyramids given)": (
            lambda st, nxt: track(cfg.lk, st.prev_pyr, nxt, pts),
            nxt,
        ),
        "image encoder": (lambda st, fr: dp._feature(cfg, params, fr), fr),
        "all before sampling": (lambda st, fr: dp._prepare(cfg, params, st, fr), fr),
    }
    out = {}
    for part, (f, arg) in fns.items():
        c = jax.jit(f).lower(st, arg).compile()
        out[part] = _median_time(c, (st, arg), reps)[0] * 1e3
    return out


def _median_time(compiled, a, reps: int):
    """(median seconds, all timings) of synchronised calls after one warm-up call."""
    import jax

    jax.block_until_ready(compiled(*a))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*a))
    one = time.perf_counter() - t0
    ts = []
    for _ in range(int(min(reps, max(3, 3.0 / max(one, 1e-4))))):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*a))
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), ts


def _tracker(r) -> str:
    """How a row's LK tracker ran: its loop ("while", "fixed") in XLA, or "pallas"."""
    return "pallas" if r.get("lk_impl") == "pallas" else r.get("lk_loop", "while")


def _encoder(r) -> str:
    """A row's image-encoder convolutions (rows before session 10 ran cuDNN's; session 10's
    first rows named GEMM convolutions in their knobs)."""
    return r.get("encoder_conv_impl") or (
        "matmul" if "encoder matmul" in r.get("knobs", "") else "xla"
    )


def _knob_label(r) -> str:
    """ ", knobs" for a row's sampler knobs and XLA flags ('' if none; the encoder has a column
    of its own)."""
    knobs = r.get("knobs", "").replace("encoder matmul", "").strip(", ")
    if r.get("xla_flags"):
        knobs = ", ".join(k for k in (knobs, f"XLA_FLAGS={r['xla_flags']}") if k)
    return f", {knobs}" if knobs else ""


def _with_conv(run) -> list:
    """A run's parts, each with the convolutions and knobs of its frame row (parts written
    before they recorded them take them from the one-environment row of the same scheduler)."""
    one = {r["scheduler"]: r for r in run["rows"] if r["envs"] == 1}
    return [
        {
            "conv_impl": one.get(p["scheduler"], {}).get("conv_impl"),
            "knobs": one.get(p["scheduler"], {}).get("knobs", ""),
            "encoder_conv_impl": _encoder(one.get(p["scheduler"], {})),
            **p,
        }
        for p in run.get("parts", [])
    ]


def parts_report(parts) -> str:
    """The one-environment frame's parts, each jitted and timed alone (``--breakdown``), and
    what is left of the frame for sampling and validity."""
    lines = [
        "| scheduler | convolutions | encoder | LK tracker | part (jitted alone) | ms "
        "| of the frame's ms |",
        "|---|---|---|---|---|---:|---:|",
    ]
    for r in parts:
        dt = r.get("dtype", "float32")
        sched = r["scheduler"] if dt == "float32" else f"{r['scheduler']} {dt}"
        sched += _knob_label(r)
        head = f"| {sched} | {r.get('conv_impl') or '-'} | {_encoder(r)} | {_tracker(r)} |"
        lines.append(f"{head} {r['part']} | {r['ms']:.3f} | {r['frame_ms']:.3f} |")
        if r["part"] == "all before sampling":
            rest = r["frame_ms"] - r["ms"]
            lines.append(
                f"{head} the rest (sampling, validity) | {rest:.3f} | {r['frame_ms']:.3f} |"
            )
    return "\n".join(lines)


def report(info, rows) -> str:
    lines = [
        f"Card: {info['device']}; jax {info['jax']}; checkpoint {info['checkpoint']}. "
        f"One DiPPeST frame, R + 1 = 4 candidates; paper anchor {PAPER_S_PER_FRAME} s/frame.",
        "",
        "| scheduler | convolutions | encoder | batch horizon | envs | ms / frame "
        "| env-frames / s | compile s | x paper | target |",
        "|---|---|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        t = r["target_ms"]
        ok = t is not None and r["ms_per_frame"] <= t
        verdict = "-" if t is None else f"<= {t:.0f} ms: {'met' if ok else 'missed'}"
        dt = r.get("dtype", "float32")
        sched = r["scheduler"] if dt == "float32" else f"{r['scheduler']} {dt}"
        if _tracker(r) == "pallas":
            sched += ", LK pallas"
        elif r.get("lk_loop", "while") != "while":
            sched += f", LK loop {r['lk_loop']}"
        if r.get("guidance", 0.0):
            sched += f", guidance {r['guidance']:g}"
        sched += _knob_label(r)
        lines.append(
            f"| {sched} | {r.get('conv_impl', 'xla')}"  # rows before the GEMM default: xla
            f" | {_encoder(r)} | {r.get('batch_horizon', 'own')} | {r['envs']} | "
            f"{r['ms_per_frame']:.2f} | "
            f"{r['env_frames_per_s']:.0f} | {r['compile_s']:.1f} | "
            f"{r['speedup_vs_paper_per_env']:.0f}x | {verdict} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
