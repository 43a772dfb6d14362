"""Closed-loop benchmark with DiPPeST in the loop (``dippest_jax.sim.planned``): every robot
renders its head camera, plans a local path with DiPPeST on it, deprojects it onto the floor and
walks it.

    python experiments/bench_planned.py --envs 1,64,1024 --frames 10 --out out/bench_planned.json

One rollout call = the first frame's global plan (``init``, inside the timed call) and then
``--frames`` frames of (render + DiPPeST step + ``--steps-per-frame`` control steps) for every
environment. The shipped checkpoint (``--checkpoint``; ``--global-checkpoint``: the global plan
from another), DDIM-10 (``--scheduler``), R = 3, the default camera (100x100, the planner's
frame), the ``kinematic_static_medium`` scenes. Compile time apart; then the median of
``--reps`` synchronised calls. Reports planned frames / s (environments x frames per second)
and control steps / s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path


def report(rows, info) -> str:
    out = [
        f"Card: {info['device']}; jax {info['jax']}; checkpoint {info['checkpoint']}; "
        + (f"global plan {info['global_checkpoint']}; " if info.get("global_checkpoint") else "")
        + f"{info['frames']} frames x {info['steps_per_frame']} control steps a rollout.",
        "",
        "| scheduler | envs | ms / rollout | env-frames / s | control steps / s "
        "| valid plans | compile s |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        out.append(
            f"| {r['scheduler']} | {r['envs']} | {r['ms']:.1f} | {r['frames_per_s']:.0f} "
            f"| {r['steps_per_s']:.0f} | {100 * r['valid_fraction']:.0f} % | {r['compile_s']:.1f} |"
        )
    return "\n".join(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", default="1,64,1024")
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--steps-per-frame", type=int, default=5)
    p.add_argument("--scheduler", default="ddim", choices=("ddim", "ddpm"))
    p.add_argument("--steps", type=int, default=10, help="denoising steps")
    p.add_argument("--env", default="kinematic_static_medium")
    p.add_argument("--checkpoint", default=None, help="default: the shipped checkpoint")
    p.add_argument(
        "--global-checkpoint",
        help="another checkpoint for the first frame's global plan (default: --checkpoint's)",
    )
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--out", default="out/bench_planned.json")
    p.add_argument("--report", help="print the table of this JSON file and stop")
    a = p.parse_args(argv)
    if a.report:
        d = json.loads(Path(a.report).read_text())
        print(report(d["rows"], d["info"]))
        return

    from functools import partial

    import jax
    import numpy as np

    from dippest_jax.planning.dippest import DiPPeSTConfig
    from dippest_jax.planning.planner import load_planner
    from dippest_jax.sim.planned import PlannedConfig, make_planned_rollout
    from mjx_env.kinematic import reset
    from mjx_env.registry import make_env

    planner = load_planner(a.checkpoint)
    env_cfg = make_env(a.env)
    hw = (env_cfg.camera.height, env_cfg.camera.width)
    dcfg = DiPPeSTConfig(
        model=planner.cfg,
        scheduler=a.scheduler,
        steps=a.steps,
        frame_hw=hw,
        schedule=planner.schedule,
    )
    glob = load_planner(a.global_checkpoint) if a.global_checkpoint else None
    pcfg = PlannedConfig(
        planner=dcfg,
        n_frames=a.frames,
        steps_per_frame=a.steps_per_frame,
        global_model=None if glob is None else glob.cfg,
        global_schedule=None if glob is None else glob.schedule,
    )
    g_params = None if glob is None else glob.params
    dev = jax.devices()[0]
    src = Path(planner.source).resolve()
    root = Path(__file__).resolve().parents[1]
    src = src.relative_to(root) if src.is_relative_to(root) else src
    info = dict(
        device=dev.device_kind,
        jax=jax.__version__,
        checkpoint=str(src),
        global_checkpoint=a.global_checkpoint,
        frames=a.frames,
        steps_per_frame=a.steps_per_frame,
        env=a.env,
    )
    roll = make_planned_rollout(env_cfg, pcfg)
    rows = []
    sched = f"{a.scheduler}{a.steps}"
    for n in (int(v) for v in a.envs.split(",")):
        envs = jax.jit(jax.vmap(partial(reset, env_cfg)))(jax.random.split(jax.random.key(0), n))
        keys = jax.random.split(jax.random.key(1), n)
        t0 = time.perf_counter()
        compiled = roll.lower(planner.params, envs, keys, g_params).compile()
        compile_s = time.perf_counter() - t0
        _, log = jax.block_until_ready(compiled(planner.params, envs, keys, g_params))
        ts = []
        for _ in range(a.reps):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(planner.params, envs, keys, g_params))
            ts.append(time.perf_counter() - t0)
        s = statistics.median(ts)
        row = dict(
            scheduler=sched,
            envs=n,
            ms=1e3 * s,
            frames_per_s=n * a.frames / s,
            steps_per_s=n * a.frames * a.steps_per_frame / s,
            valid_fraction=float(np.mean(np.asarray(log.valid))),
            compile_s=compile_s,
        )
        rows.append(row)
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)  # after every row: a cut run keeps it
        Path(a.out).write_text(json.dumps(dict(info=info, rows=rows), indent=1))
        print(
            f"{dev.device_kind} {sched} envs={n:>5}: {row['ms']:.1f} ms a rollout, "
            f"{row['frames_per_s']:.0f} env-frames/s, compile {compile_s:.1f} s",
            flush=True,
        )
    print()
    print(report(rows, info))


if __name__ == "__main__":
    main()
