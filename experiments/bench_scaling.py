"""Multi-device scaling: planning throughput and closed-loop env steps/s on 1, 2, 4, 8 devices.

    python experiments/bench_scaling.py --devices 1,2,4,8 --batches 4096,16384 \
        --out out/bench_scaling.json
    python experiments/bench_scaling.py --report out/bench_scaling.json

Strong scaling: the global batch is fixed and split over the first n devices of one
``dippest_jax.parallel.env_mesh`` (``Planner.plan(mesh=...)``, ``make_rollout(mesh=...)``).
Planning: one ``Planner.plan`` call (shipped checkpoint, 100x100 held-out maps, horizon 64,
1 sample) for DDIM-10 and DDPM-100, in plans/s. Closed loop: ``--rollout-steps`` steps of
``mjx_env.kinematic.closed_loop_step`` (head-camera render at ``--res``, pure pursuit, kinematic
step) in one jitted scan, in env steps/s. DiPPeST closed loop (``--planned-frames`` > 0):
``dippest_jax.sim.planned.make_planned_rollout(mesh=...)``, that many frames of (render, DiPPeST
step, 5 control steps) after the global plan, in env-frames/s. Efficiency = throughput(n) / (n x
throughput(1)). Compile time is excluded (first call), then the median of ``--reps``
synchronised calls. Devices that are not there are skipped; batches that do not divide by n are
skipped; a case that does not fit a device's memory is reported as "out of memory" and the run
goes on. On several hosts, start one process per host with ``DIPPEST_COORDINATOR=host:port``,
``DIPPEST_NUM_PROCESSES`` and ``DIPPEST_PROCESS_ID`` set (``dippest_jax.parallel``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from functools import partial
from pathlib import Path


def _timed(fn, reps):
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return first, statistics.median(ts)


def _row(kind, case, batch, devices, per_call, fn, reps) -> dict:
    """Time ``fn`` (an array out) and make its row; ``per_call``: units of work per call. A case
    that does not fit the device's memory gives a row with ``error`` (and no time) instead of
    ending the run."""
    import jax

    row = dict(kind=kind, case=case, batch=batch, devices=devices)
    try:
        first, med = _timed(fn, reps)
    except jax.errors.JaxRuntimeError as e:
        if "RESOURCE_EXHAUSTED" not in str(e):
            raise
        row.update(ms=None, per_s=None, compile_s=None, error="out of memory")
    else:
        row.update(ms=med * 1e3, per_s=per_call / med, compile_s=first - med)
    print(json.dumps(row), flush=True)
    return row


def _env_rows(kind, case, ecfg, batches, counts, run, per_env, reps) -> list:
    """Rows of a closed-loop workload: for each global batch and device count, reset the
    environments on an ``env_mesh`` of that many devices, then time ``run(mesh)(states, keys)``
    (an array out); ``per_env``: units of work per environment per call (steps or frames)."""
    import jax

    from dippest_jax.parallel import env_mesh, shard_batch
    from mjx_env.kinematic import make_batched

    rows = []
    for b in batches:
        for n in counts:
            if b % n:
                continue
            mesh = env_mesh(n)
            reset, _, _ = make_batched(ecfg, mesh=mesh)
            states = reset(shard_batch(mesh, jax.random.split(jax.random.key(1), b)))
            keys = shard_batch(mesh, jax.random.split(jax.random.key(2), b))
            fn = run(mesh)
            call = lambda fn=fn, st=states, k=keys: fn(st, k)  # noqa: E731
            rows.append(_row(kind, case, b, n, b * per_env, call, reps))
    return rows


def report(rows, info) -> str:
    base = {
        (r["kind"], r["case"], r["batch"]): r["per_s"]
        for r in rows
        if r["devices"] == 1 and r.get("per_s")
    }
    out = [
        f"Devices: {info['devices']}; jax {info['jax']}. Strong scaling (fixed global batch).",
        "",
        "| workload | case | global batch | devices | ms / call | per s | compile s | efficiency |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        if r.get("error"):
            head = f"| {r['kind']} | {r['case']} | {r['batch']} | {r['devices']} |"
            out.append(f"{head} {r['error']} | - | - | - |")
            continue
        b1 = base.get((r["kind"], r["case"], r["batch"]))
        eff = f"{r['per_s'] / (r['devices'] * b1):.0%}" if b1 else "-"
        unit = {"plan": "plans", "planned": "env-frames"}.get(r["kind"], "env steps")
        out.append(
            f"| {r['kind']} | {r['case']} | {r['batch']} | {r['devices']} | {r['ms']:.2f} | "
            f"{r['per_s']:.0f} {unit} | {r['compile_s']:.1f} | {eff} |"
        )
    return "\n".join(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--devices", default="1,2,4,8", help="device counts to run")
    p.add_argument("--batches", default="4096", help="global batch sizes")
    p.add_argument("--schedulers", default="ddim10,ddpm100")
    p.add_argument("--checkpoint", default=None, help="default: the shipped checkpoint")
    p.add_argument("--rollout-steps", type=int, default=20)
    p.add_argument("--res", default="100x100")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--skip-plan", action="store_true")
    p.add_argument("--skip-rollout", action="store_true")
    p.add_argument(
        "--planned-frames",
        type=int,
        default=0,
        help="> 0: also time the DiPPeST closed loop (dippest_jax.sim.planned), this many frames",
    )
    p.add_argument("--out", default="out/bench_scaling.json")
    p.add_argument("--report", nargs="+", default=None, help="print the table of JSON files")
    args = p.parse_args(argv)
    if args.report:
        for f in args.report:
            d = json.loads(Path(f).read_text())
            print(report(d["rows"], d["info"]))
        return 0

    import jax
    import numpy as np

    from dippest_jax.parallel import env_mesh, initialize_distributed
    from dippest_jax.planning.planner import load_planner
    from dippest_jax.training.data import make_problems, to_rgb
    from mjx_env.camera import d435i
    from mjx_env.kinematic import EnvConfig, RolloutConfig, make_rollout
    from mjx_env.scene import make_scene_config

    initialize_distributed()  # several hosts: $DIPPEST_COORDINATOR etc. (no-op on one)
    avail = len(jax.devices())
    counts = [n for n in (int(v) for v in args.devices.split(",")) if n <= avail]
    batches = [int(v) for v in args.batches.split(",")]
    info = {
        "devices": f"{avail} x {jax.devices()[0].device_kind}",
        "jax": jax.__version__,
        "device_counts": counts,
    }
    print(info["devices"], flush=True)
    rows = []
    if not args.skip_plan:
        planner = load_planner(args.checkpoint)
        probs = make_problems(10**6, min(max(batches), 512))
        for b in batches:
            idx = np.arange(b) % len(probs["free"])
            images = np.stack([to_rgb(probs["free"][i]) for i in idx])
            starts, goals = probs["start"][idx], probs["goal"][idx]
            for case in args.schedulers.split(","):
                sch, steps = ("ddim", int(case[4:])) if case.startswith("ddim") else ("ddpm", 100)
                for n in counts:
                    if b % n:
                        continue
                    call = partial(
                        planner.plan,
                        images,
                        starts,
                        goals,
                        jax.random.key(0),
                        scheduler=sch,
                        steps=steps,
                        horizon=64,
                        inpaint=True,
                        mesh=env_mesh(n),
                    )
                    fn = lambda call=call: call().paths  # noqa: E731
                    rows.append(_row("plan", case, b, n, b, fn, args.reps))
    if not args.skip_rollout:
        w, h = (int(v) for v in args.res.split("x"))
        ecfg = EnvConfig(scene=make_scene_config("static_medium"), camera=d435i(w, h))
        rc = RolloutConfig(n_steps=args.rollout_steps)

        def run(mesh):
            f = make_rollout(ecfg, rc, mesh=mesh)
            return lambda st, _: f(st).pose

        case = f"closed loop {args.res}"
        rows += _env_rows("rollout", case, ecfg, batches, counts, run, rc.n_steps, args.reps)
    if args.planned_frames > 0:
        from dippest_jax.planning.dippest import DiPPeSTConfig
        from dippest_jax.sim.planned import PlannedConfig, make_planned_rollout

        w, h = (int(v) for v in args.res.split("x"))
        ecfg = EnvConfig(scene=make_scene_config("static_medium"), camera=d435i(w, h))
        planner = load_planner(args.checkpoint)
        dcfg = DiPPeSTConfig(model=planner.cfg, frame_hw=(h, w), schedule=planner.schedule)
        pc = PlannedConfig(planner=dcfg, n_frames=args.planned_frames, steps_per_frame=5)

        def run(mesh):
            f = make_planned_rollout(ecfg, pc, mesh=mesh)
            return lambda st, keys: f(planner.params, st, keys)[0].env.pose

        case = f"DiPPeST closed loop {args.res}"
        rows += _env_rows("planned", case, ecfg, batches, counts, run, pc.n_frames, args.reps)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"info": info, "rows": rows}, indent=1) + "\n")
    print("\n" + report(rows, info))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
