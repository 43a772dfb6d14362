"""DiPPeST local-planner benchmark: one full frame (LK tracking + waypoint selection + ROI + local
goal + DiPPeR sampling of R + 1 candidates + validity) for 1 and for many environments.

    python experiments/bench_local.py --envs 1,64,1024,4096 --schedulers ddim10,ddpm100 \
        --out out/bench_local.json

Uses a shipped checkpoint (``--checkpoint``, default DiPPeST's local network,
``checkpoints/dipper_wave_fast``: map-reading, one U-Net level, 50 px; ``DEFAULT_LOCAL_CHECKPOINT``)
and the default ``DiPPeSTConfig`` (100x100 frames, horizon buckets (32, 64, 128), R = 3, so 4
candidates per frame). Frames: colourised held-out maps from the project's generator, the next
frame shifted one pixel (a robot moving forwards). One environment runs ``jax.jit(step)`` (only
its own bucket is sampled); a batch runs ``make_batched`` (vmapped, every bucket sampled, see
``dippest_jax.planning.dippest``). Times: compile separately, then the median of repeats of one
synchronised call. The paper's anchor is 0.42 s per frame on an RTX 3090.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time
from pathlib import Path

from common import add_common_args, add_exec_args, exec_config, parse_method, run_info

from dippest_jax.cli._args import frame_guidance_spec

PAPER_S_PER_FRAME = 0.42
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
    p.add_argument(
        "--schedulers",
        default="ddim10,ddpm100",
        help="comma list of step rules with their step counts (ddim10, ddpm100, ddim2, ...)",
    )
    add_common_args(p, "out/bench_local.json", reps=20, budget=300.0)
    p.add_argument(
        "--batch-horizon",
        default="own",
        choices=("own", "max"),
        help="batched step: each env its own bucket (every bucket computed) or the batch's max",
    )
    p.add_argument(
        "--lk-loop",
        default="while",
        choices=("while", "fixed"),
        help="LKConfig.loop: how the tracker's Newton iterations run (same result; tracker jax)",
    )
    p.add_argument(
        "--guidance",
        type=frame_guidance_spec,
        default=0.0,
        help="obstacle-cost guidance of every candidate (DiPPeSTConfig.guidance, "
        "dippest.frame_guidance): 'recorded', the checkpoint's own (its route terms and band "
        "steps included; its route noise and route start left out: a frame's candidates share "
        "one set of fields), 'none' or 0 (off), or a scale (the recorded settings at that scale)",
    )
    p.add_argument(
        "--breakdown",
        action="store_true",
        help="1 env: also time the frame's parts alone (LK tracking with its pyramid, image "
        "encoder, everything before sampling)",
    )
    p.add_argument(
        "--net-size",
        type=int,
        help="run a map-reading network on images of this side, px (Planner.at_size: the same "
        "weights, the wavefront's sweeps scaled with the side; e.g. 50 for dipper_wave, the "
        "size its weights were trained at); default: the checkpoint's",
    )
    add_exec_args(p)
    p.add_argument("--report", nargs="+", help="print the table of these JSON files and stop")
    args = p.parse_args(argv)
    for sname in args.schedulers.split(","):
        if parse_method(sname) is None:
            p.error(
                f"--schedulers: unknown {sname!r}; expected a rule and a step count, e.g. ddim10"
            )
    if args.report:
        runs = [json.loads(Path(f).read_text()) for f in args.report]
        print(report(runs[0]["info"], [r for run in runs for r in run["rows"]]))
        parts = [p for run in runs for p in run.get("parts", [])]
        if parts:
            print()
            print(parts_report(parts))
        return
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    ex = exec_config(args)  # a bad choice fails here, before any work

    import jax
    import jax.numpy as jnp

    from dippest_jax.planning.dippest import (
        DiPPeSTConfig,
        batch_exec,
        frame_guidance,
        init,
        make_batched,
        step,
    )
    from dippest_jax.planning.lk import LKConfig
    from dippest_jax.planning.planner import DEFAULT_LOCAL_CHECKPOINT, load_planner

    planner = load_planner(args.checkpoint or DEFAULT_LOCAL_CHECKPOINT)
    if args.net_size:
        try:
            planner = planner.at_size(args.net_size)
        except ValueError as e:
            p.error(f"--net-size: {e}")
    mcfg, params = planner.cfg, planner.params
    guide = frame_guidance(planner.guidance, args.guidance)
    guide_record = dataclasses.asdict(guide) if guide.on else 0.0
    info = run_info(planner.source)
    rows, parts = [], []
    t_start = time.perf_counter()
    envs = [int(v) for v in args.envs.split(",")]
    first_all, next_all, goals_all = frames(max(envs))
    for sname in args.schedulers.split(","):
        kind, steps = parse_method(sname)
        cfg = DiPPeSTConfig(
            model=mcfg,
            lk=LKConfig(loop=args.lk_loop),
            scheduler=kind,
            steps=steps,
            batch_horizon=args.batch_horizon,
            guidance=guide,
            schedule=planner.schedule,
            exec=ex,
        )
        init_b, step_b = make_batched(cfg)
        for n in envs:
            if time.perf_counter() - t_start > args.budget:
                print("budget reached; stopping", flush=True)
                break
            f0, f1 = jnp.asarray(first_all[:n]), jnp.asarray(next_all[:n])
            goals = jnp.asarray(goals_all[:n])
            starts = jnp.broadcast_to(cfg.current, goals.shape)
            keys = jax.random.split(jax.random.key(0), n)
            resolved = batch_exec(cfg, n, cfg.horizon_buckets)
            if n == 1:
                c1 = dataclasses.replace(cfg, exec=resolved)
                st = jax.jit(lambda prm, fr, s, g, k, c=c1: init(c, prm, fr, s, g, k))(
                    params, f0[0], starts[0], goals[0], keys[0]
                )
                fn = jax.jit(lambda prm, st, fr, c=c1: step(c, prm, st, fr))
                a = (params, st, f1[0])
            else:
                st = init_b(params, f0, starts, goals, keys)
                fn, a = step_b, (params, st, f1)
            jax.block_until_ready(st)
            t0 = time.perf_counter()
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
                guidance=guide_record,
                batch_horizon=args.batch_horizon,
                net_size=mcfg.layout.image_size[0],
                exec=_exec_record(resolved),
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
                f"{info['device']} {sname:7s} envs={n:5d}: {med * 1e3:9.2f} ms/frame "
                f"{n / med:10.0f} env-frames/s  compile {t_compile:5.1f} s"
                + (f"  target {target:.0f} ms" if target else ""),
                flush=True,
            )
            if args.breakdown and n == 1:
                for part, ms in _breakdown(c1, params, a[1], a[2], args.reps).items():
                    parts.append(
                        dict(scheduler=sname, exec=row["exec"], lk_loop=args.lk_loop, part=part,
                             ms=ms, frame_ms=med * 1e3, net_size=row["net_size"])
                    )  # fmt: skip
                    print(f"  {part}: {ms:.3f} ms of {med * 1e3:.3f}", flush=True)
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            out = {"info": info, "rows": rows, **({"parts": parts} if parts else {})}
            Path(args.out).write_text(json.dumps(out, indent=1))
    print()
    print(report(info, rows))
    if parts:
        print()
        print(parts_report(parts))


def _exec_record(ex) -> dict:
    """A resolved ExecConfig as a row records it."""
    return dict(
        conv=ex.conv,
        encoder_conv=ex.encoder_conv,
        tracker=ex.tracker,
        dtype=ex.dtype or "model",
        unroll=ex.unroll,
        band_unroll=ex.band_unroll,
        wave_check=ex.wave_check,
        wave_impl=ex.wave_impl,
        band_impl=ex.band_impl,
        hoist_film=ex.hoist_film,
        kernels=ex.kernels.__dict__,
    )


def _breakdown(cfg, params, st, fr, reps: int) -> dict:
    """The one-environment frame's parts, each jitted and timed alone -> {part: ms}."""
    import jax
    import jax.numpy as jnp

    from dippest_jax.planning import dippest as dp
    from dippest_jax.planning.lk import build_pyramid, to_gray, track

    pts = jnp.concatenate([st.waypoints, st.goal[None]])
    nxt = jax.jit(lambda fr: build_pyramid(cfg.lk, to_gray(fr)))(fr)
    trk = cfg.exec.tracker
    pyr = lambda fr: build_pyramid(cfg.lk, to_gray(fr))
    fns = {
        "LK tracking + pyramid": (lambda st, fr: track(cfg.lk, st.prev_pyr, pyr(fr), pts, trk), fr),
        "of it: LK tracking (pyramids given)": (
            lambda st, nxt: track(cfg.lk, st.prev_pyr, nxt, pts, trk),
            nxt,
        ),
        "image encoder": (lambda st, fr: dp._encode(cfg, params, fr, cfg.current, st.goal), fr),
        "all before sampling": (lambda st, fr: dp._prepare(cfg, params, st, fr), fr),
    }
    loc = cfg.model.local
    if loc is not None and loc.propagate:  # the encoder's wavefront alone, on the frame's costs
        from dippest_jax.model.api import encode_problem, pixels_to_net
        from dippest_jax.model.networks import wavefront
        from dippest_jax.planning.planner import prepare_images

        img = prepare_images(cfg.model, fr[None])
        s = pixels_to_net(cfg.model, cfg.current[None], cfg.frame_hw)
        g = pixels_to_net(cfg.model, st.goal[None], cfg.frame_hw)
        *_, (cost, seeds) = encode_problem(cfg.model, params, img, s, g, with_costs=True)
        check, impl = cfg.exec.wave_check, cfg.exec.wave_impl
        fns["of it: wavefront"] = (
            lambda st, cs: wavefront(cs[0], cs[1], loc.propagate, check, impl),
            (cost, seeds),
        )
        order = ("LK tracking + pyramid", "of it: LK tracking (pyramids given)", "image encoder")
        fns = {k: fns[k] for k in (*order, "of it: wavefront", "all before sampling")}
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


def _ex(r) -> dict:
    """A row's execution record (rows from before ``exec`` was recorded as one: their fields)."""
    if "exec" in r:
        return r["exec"]
    knobs = r.get("knobs", "")
    return dict(
        conv=r.get("conv_impl", "xla"),
        encoder_conv=r.get("encoder_conv_impl")
        or ("matmul" if "encoder matmul" in knobs else "xla"),
        tracker="pallas" if r.get("lk_impl") == "pallas" else "jax",
        dtype=r.get("dtype", "float32"),
        label=knobs.replace("encoder matmul", "").strip(", "),
    )


def _label(r) -> str:
    """The row's scheduler and whatever ran away from the defaults."""
    e = _ex(r)
    out = [r["scheduler"]]
    if e.get("dtype") not in (None, "model", "float32"):
        out[0] += f" {e['dtype']}"
    if e.get("tracker") == "pallas":
        out.append("LK pallas")
    elif r.get("lk_loop", "while") != "while":
        out.append(f"LK loop {r['lk_loop']}")
    g = r.get("guidance", 0.0)
    if isinstance(g, dict):
        out.append(
            f"guidance {g['scale']:g}, route {g['route']:g}, progress {g['progress']:g}, "
            f"{g['iters']} band steps"
        )
    elif g:
        out.append(f"guidance {g:g}")
    if r.get("net_size") and r["net_size"] != 100:
        out.append(f"net {r['net_size']} px")
    if e.get("unroll", 1) != 1:
        out.append(f"unroll {e['unroll']}")
    if e.get("label"):
        out.append(e["label"])
    if r.get("xla_flags"):
        out.append(f"XLA_FLAGS={r['xla_flags']}")
    return ", ".join(out)


def parts_report(parts) -> str:
    """The one-environment frame's parts, each jitted and timed alone (``--breakdown``), and
    what is left of the frame for sampling and validity."""
    lines = [
        "| scheduler | convolutions | encoder | part (jitted alone) | ms | of the frame's ms |",
        "|---|---|---|---|---:|---:|",
    ]
    for r in parts:
        e = _ex(r)
        head = f"| {_label(r)} | {e.get('conv') or '-'} | {e.get('encoder_conv')} |"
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
        e = _ex(r)
        lines.append(
            f"| {_label(r)} | {e.get('conv')} | {e.get('encoder_conv')} | "
            f"{r.get('batch_horizon', 'own')} | {r['envs']} | {r['ms_per_frame']:.2f} | "
            f"{r['env_frames_per_s']:.0f} | {r['compile_s']:.1f} | "
            f"{r['speedup_vs_paper_per_env']:.0f}x | {verdict} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
