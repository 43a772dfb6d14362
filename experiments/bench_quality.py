"""Quality against latency for every denoising method, on the same held-out problems.

    python experiments/bench_quality.py --checkpoint checkpoints/dipper_bw \
        [--student checkpoints/dipper_student] --n 200 --out out/bench_quality.json

Methods: DDPM-100, DDIM-{2,5,10,20}, DPM-Solver++ (2M)-{5,10} (or any step count of these
rules, e.g. ``ddim3``) and, with ``--student``, a
progressively distilled student (``dippest_jax.training.distill``) at its recorded step count.
Per method: held-out success at 1 and 8 samples (``make_problems(seed=1000000)``, endpoint
inpainting, the planner's default horizon; ``dippest_jax.training.evaluate``), the length
ratio at 8 samples, the latency of one planning call at batch 1 and plans/s at batch 1,024
(inputs on the device; synchronised repeats after a compile; meaningful on a GPU), with the
card. ``--guidance off`` samples without the checkpoints' obstacle-cost guidance. Writes the
JSON, prints a markdown table and draws success against latency (the Pareto front) as a PNG
beside the JSON. ``--quick``: 1 sample only, 64 problems, batch 64 for throughput (a CPU smoke run).
Warm-started replanning is measured in the closed loop (``DiPPeSTConfig.warm_steps``), not here.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from common import (
    add_common_args,
    add_exec_args,
    exec_config,
    median_time,
    parse_method,
    run_info,
)

# the default methods (any step count of their rules is taken: common.parse_method)
METHODS = ("ddpm100", "ddim2", "ddim5", "ddim10", "ddim20", "dpm++2m-5", "dpm++2m-10")


def measure(planner, name, scheduler, steps, problems, args, ex) -> dict:
    import jax

    from dippest_jax.training.data import to_rgb
    from dippest_jax.training.evaluate import evaluate

    kw = dict(scheduler=scheduler, steps=steps, exec=ex)
    g = planner.guidance
    row = dict(method=name, scheduler=str(scheduler), steps=steps, checkpoint=planner.source,
               guidance=float(g.scale) if g.on else 0.0)  # fmt: skip
    t0 = time.perf_counter()
    say = lambda what: print(f"  {name}: {what} ({time.perf_counter() - t0:.0f} s)", flush=True)
    for s in (1,) if args.quick else (1, 8):
        say(f"held-out problems at {s} sample{'s' if s > 1 else ''}")
        ev = evaluate(planner, problems, batch=args.eval_batch, num_samples=s, **kw)
        row[f"success_{s}"] = ev["summary"]["all"]["success"]
        row[f"line_blocked_{s}"] = ev["summary"]["line:blocked"]["success"]
        row[f"length_ratio_{s}"] = ev["summary"]["all"]["length_ratio"]
    img = np.stack([to_rgb(f) for f in problems["free"][:1]])
    one = lambda: planner.plan(img, problems["start"][:1], problems["goal"][:1],
                               jax.random.key(0), **kw).paths  # fmt: skip
    say("batch-1 latency")
    row["latency_ms_b1"] = median_time(one, args.reps) * 1e3
    b = args.throughput_batch
    say(f"plans/s at batch {b}")
    idx = np.arange(b) % len(problems["free"])
    # the batch's inputs on the device, as a large-scale evaluation holds them: the timing is the
    # planning program's, not the host-to-device copy of 4,096 images
    imgs, st, go = jax.device_put(
        (np.stack([to_rgb(f) for f in problems["free"][idx]]), problems["start"][idx],
         problems["goal"][idx])
    )  # fmt: skip
    many = lambda: planner.plan(imgs, st, go, jax.random.key(1), **kw).paths
    row[f"plans_per_s_b{b}"] = b / median_time(many, max(2, args.reps // 4))
    return row


def report(info, rows, throughput_batch) -> str:
    tb = throughput_batch
    lines = [
        f"Card: {info['device']}; jax {info['jax']}; {info.get('date', '')}; held-out problems: "
        f"{info['n']} (seed 1000000), endpoint inpainting, default horizon.",
        "",
        "| method | checkpoint | guidance | success, 1 sample | line blocked, 1 "
        f"| success, 8 samples | length ratio, 8 | ms, batch 1 | plans/s, batch {tb} |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    pct = lambda v: "-" if v is None else f"{100 * v:.1f} %"
    num = lambda v, f: "-" if v is None or v != v else f.format(v)
    gd = lambda v: "recorded" if v is None else ("off" if v == 0 else f"{v:g}")
    for r in rows:
        lines.append(
            f"| {r['method']} | {Path(r['checkpoint']).name} | {gd(r.get('guidance'))} "
            f"| {pct(r.get('success_1'))} "
            f"| {pct(r.get('line_blocked_1'))} | {pct(r.get('success_8'))} "
            f"| {num(r.get('length_ratio_8'), '{:.3f}')} | {r['latency_ms_b1']:.2f} "
            f"| {r.get(f'plans_per_s_b{tb}', float('nan')):.0f} |"
        )
    return "\n".join(lines)


def pareto_png(rows, path) -> None:
    """Success (1 sample) against batch-1 latency, one point a method, the front joined."""
    import cv2

    w, h, m = 720, 480, 60
    img = np.full((h, w, 3), 255, np.uint8)
    lat = np.array([r["latency_ms_b1"] for r in rows])
    suc = np.array([r["success_1"] for r in rows])
    lo, hi = np.log10(lat.min()) - 0.1, np.log10(lat.max()) + 0.1
    px = lambda lt, s: (int(m + (np.log10(lt) - lo) / (hi - lo) * (w - 2 * m)),
                        int(h - m - s * (h - 2 * m)))  # fmt: skip
    cv2.rectangle(img, (m, m), (w - m, h - m), (0, 0, 0), 1)
    order = np.argsort(lat)
    front, best = [], -1.0
    for i in order:
        if suc[i] > best:
            front.append(px(lat[i], suc[i]))
            best = suc[i]
    for a, b in zip(front, front[1:], strict=False):
        cv2.line(img, a, b, (40, 160, 40), 2)
    for r, lt, s in zip(rows, lat, suc, strict=True):
        p = px(lt, s)
        cv2.circle(img, p, 5, (200, 60, 30), -1)
        cv2.putText(img, r["method"], (p[0] + 6, p[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    cv2.putText(img, "batch-1 latency (ms, log)", (w // 2 - 90, h - 20),
                cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    cv2.putText(img, "held-out success, 1 sample", (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    for s in (0.0, 0.5, 1.0):
        cv2.putText(img, f"{s:.1f}", (m - 35, px(lat.min(), s)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4, (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    add_common_args(p, "out/bench_quality.json", reps=10, budget=1e9)
    p.add_argument(
        "--student", help="a distilled student checkpoint (dippest_jax.training.distill)"
    )
    p.add_argument(
        "--methods",
        default=",".join(METHODS),
        help="comma list of " + ", ".join(METHODS) + " (or any step count: ddim3, dpm++2m-7, "
        "ddpm50, ddim-trailing4, ddim-rho3-2: DDIM on a power grid)",
    )
    p.add_argument("--n", type=int, default=200, help="held-out problems")
    p.add_argument("--eval-batch", type=int, default=200)
    p.add_argument("--throughput-batch", type=int, default=1024)
    p.add_argument("--quick", action="store_true", help="1 sample, a CPU smoke setting")
    p.add_argument("--report", help="print the table of this JSON file and stop")
    p.add_argument(
        "--guidance",
        choices=["recorded", "off"],
        default="recorded",
        help="obstacle-cost guidance: each checkpoint's own, as `dippest plan` (the default), "
        "or off (the paper's sampler, as DiPPeST's local frames)",
    )
    add_exec_args(p)
    args = p.parse_args(argv)
    if args.report:
        run = json.loads(Path(args.report).read_text())
        print(report(run["info"], run["rows"], run["info"]["throughput_batch"]))
        return
    ex = exec_config(args)
    for m in args.methods.split(","):
        if parse_method(m) is None:
            p.error(
                f"--methods: unknown {m!r}; expected some of {', '.join(METHODS)} or a rule "
                "with a step count (e.g. ddim3, dpm++2m-7)"
            )
    from dippest_jax.io import checkpoint
    from dippest_jax.planning.planner import load_planner
    from dippest_jax.training.data import make_problems

    guide = None if args.guidance == "recorded" else 0.0
    planner = load_planner(args.checkpoint, guidance=guide)
    problems = make_problems(10**6, args.n)
    info = run_info(planner.source, n=args.n, throughput_batch=args.throughput_batch)
    rows, t0 = [], time.perf_counter()
    todo = [(planner, m, *parse_method(m)) for m in args.methods.split(",")]
    if args.student:
        student = load_planner(args.student, guidance=guide)
        smp = checkpoint.load_config(args.student)[1]["metadata"].get("sampler", {})
        steps = int(smp.get("steps", 2))
        todo.append((student, f"student-{steps}", smp.get("scheduler", "ddim-trailing"), steps))
    for pl, name, sched, steps in todo:
        if time.perf_counter() - t0 > args.budget:
            print("budget reached; stopping", flush=True)
            break
        row = measure(pl, name, sched, steps, problems, args, ex)
        rows.append(row)
        print(f"{name:12s} success {row['success_1']:.3f} latency {row['latency_ms_b1']:.2f} ms",
              flush=True)  # fmt: skip
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"info": info, "rows": rows}, indent=1))
    print()
    print(report(info, rows, args.throughput_batch))
    if rows:
        png = Path(args.out).with_suffix(".png")
        pareto_png(rows, png)
        print(f"\nPareto plot: {png}")


if __name__ == "__main__":
    main()
