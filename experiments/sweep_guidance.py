"""Pick a network's obstacle-cost guidance scale on a validation seed.

    python experiments/sweep_guidance.py --checkpoint checkpoints/dipper_bw --scales 0 5 10 30

Plans ``--n`` problems of ``--seed`` (default 3,000,000: neither a training seed nor the
held-out seed 10**6 of ``eval_global.py``, so a scale picked here is not picked on the figures
reported), drawn at the network's own map size, with DDIM-10 (``--steps``; ``--scheduler``
another rule, e.g. ``ddim-trailing`` for a distilled student) and inpainting, once
for every guidance scale (:mod:`dippest_jax.diffusion.guidance`, its other settings at their
defaults) and every ``--samples`` count, with the same noise; ``--routes`` also sweeps the
weight of the route valley (``GuidanceConfig.route``, networks with propagated fields) and
``--progress`` the weight of the waypoints' progress along it (``GuidanceConfig.progress``),
``--caps`` the cap on the field gradients that term reads (``GuidanceConfig.progress_cap``),
``--route-noises`` the per-sample route perturbation (``GuidanceConfig.route_noise``, which
acts from the second sample on: sweep it with ``--samples 8``), ``--noise-cells`` its smoothing
length (``GuidanceConfig.route_noise_cells``), ``--route-starts`` the fraction of the reverse
process run from each sample's route (``GuidanceConfig.route_start``);
``--iters`` sweeps the band steps per reverse step (``GuidanceConfig.iters``) and ``--sigmas``
sets the obstacle cost's blur scales for the whole sweep (``GuidanceConfig.sigmas``). Prints
and writes (``--out``, JSON and a Markdown table) success, success where the straight
start-goal line is blocked, and the mean length ratio over successes. ``--record`` writes
each checkpoint's best setting (:func:`best_scale`) into its ``metadata.guidance``, which
``load_planner`` plans with by default (``Planner.guidance``). The scale that suits a network
depends on how well it reads the map: a map-blind network needs a strong push (30 for the
paper-design checkpoints); for a network whose plans already follow the map a strong push mostly
lengthens its paths (docs/local_features.md, "Light guidance"); the route terms converge over
many band steps (256 for dipper_wave_small, "Band steps").
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--checkpoint", nargs="+", default=["checkpoints/dipper_bw"])
    p.add_argument("--scales", type=float, nargs="+", default=[0, 1, 2, 3, 5, 10, 20, 30])
    p.add_argument(
        "--routes",
        type=float,
        nargs="+",
        default=[0],
        help="route-valley weights (GuidanceConfig.route; networks with propagated fields), each "
        "swept with every scale",
    )
    p.add_argument(
        "--progress",
        type=float,
        nargs="+",
        default=[0],
        help="progress weights (GuidanceConfig.progress; networks with propagated fields), "
        "each swept with every route weight and scale",
    )
    p.add_argument(
        "--caps",
        type=float,
        nargs="+",
        default=[0],
        help="caps on the progress term's field gradients (GuidanceConfig.progress_cap; 0 = "
        "none), each swept with every progress weight",
    )
    p.add_argument(
        "--route-noises",
        type=float,
        nargs="+",
        default=[0],
        help="per-sample route perturbations (GuidanceConfig.route_noise; 0 = off), each swept "
        "with the rest",
    )
    p.add_argument(
        "--noise-cells",
        type=float,
        nargs="+",
        default=[2.0],
        help="smoothing lengths of the route perturbation, in feature cells "
        "(GuidanceConfig.route_noise_cells), each swept with every route noise > 0",
    )
    p.add_argument(
        "--route-starts",
        type=float,
        nargs="+",
        default=[0],
        help="fractions of the reverse process run from each sample's route "
        "(GuidanceConfig.route_start; 0 = from noise), each swept with the rest",
    )
    p.add_argument(
        "--iters",
        type=int,
        nargs="+",
        default=[8],
        help="band steps per reverse step (GuidanceConfig.iters), each swept with the rest",
    )
    p.add_argument(
        "--sigmas",
        type=float,
        nargs="+",
        default=[1.0, 3.0, 8.0],
        help="the obstacle cost's blur scales, px of a 100 px image (GuidanceConfig.sigmas), "
        "for every row",
    )
    p.add_argument("--samples", type=int, nargs="+", default=[1])
    p.add_argument(
        "--steps", type=int, default=10, help="DDIM steps a plan (10; the guidance that suits "
        "a few-step sampler differs: e.g. 2)"
    )  # fmt: skip
    p.add_argument(
        "--scheduler", default="ddim", help="the step rule (dippest_jax.diffusion.solvers.SOLVERS;"
        " ddim-trailing for a distilled student)"
    )  # fmt: skip
    p.add_argument("--n", type=int, default=200, help="validation problems")
    p.add_argument("--seed", type=int, default=3_000_000, help="validation generator seed")
    p.add_argument("--out", default="out/sweep_guidance", help="folder for sweep.json, sweep.md")
    p.add_argument(
        "--record",
        action="store_true",
        help="write each checkpoint's best scale at the fewest samples swept (highest success, "
        "then shortest paths) into its metadata.guidance: load_planner() then plans with it",
    )
    args = p.parse_args(argv)
    for s in args.scales:
        if not 0 <= s < float("inf"):
            p.error(f"--scales: expected finite numbers >= 0, got {s}")
    if any(not 0 <= r < float("inf") for r in args.routes):
        p.error(f"--routes: expected finite numbers >= 0, got {args.routes}")
    if any(not 0 <= r < float("inf") for r in args.progress):
        p.error(f"--progress: expected finite numbers >= 0, got {args.progress}")
    if any(not 0 <= c < float("inf") for c in args.caps):
        p.error(f"--caps: expected finite numbers >= 0, got {args.caps}")
    if any(not 0 <= c < float("inf") for c in args.route_noises):
        p.error(f"--route-noises: expected finite numbers >= 0, got {args.route_noises}")
    if any(not 0 < c < float("inf") for c in args.noise_cells):
        p.error(f"--noise-cells: expected finite numbers > 0, got {args.noise_cells}")
    if any(not 0 <= c <= 1 for c in args.route_starts):
        p.error(f"--route-starts: expected numbers in [0, 1], got {args.route_starts}")
    if any(k < 1 for k in args.iters):
        p.error(f"--iters: expected counts >= 1, got {args.iters}")
    if any(not 0 < x < float("inf") for x in args.sigmas):
        p.error(f"--sigmas: expected finite numbers > 0, got {args.sigmas}")
    if any(k < 1 for k in args.samples):
        p.error(f"--samples: expected counts >= 1, got {args.samples}")
    if args.steps < 1:
        p.error(f"--steps: expected a count >= 1, got {args.steps}")
    if args.n < 1:
        p.error(f"--n: expected at least 1 problem, got {args.n}")
    from dippest_jax.diffusion.solvers import SOLVERS

    if args.scheduler not in SOLVERS:
        p.error(f"--scheduler: expected one of {', '.join(SOLVERS)}, got {args.scheduler!r}")

    from dippest_jax.diffusion.guidance import GuidanceConfig
    from dippest_jax.planning.planner import load_planner
    from dippest_jax.training.data import make_problems
    from dippest_jax.training.evaluate import evaluate, problem_kw, straight_line_free

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for ck in args.checkpoint:
        planner = load_planner(ck)
        probs = make_problems(args.seed, args.n, **problem_kw(planner))
        blocked = ~straight_line_free(probs["free"], probs["start"], probs["goal"])
        for ns in args.samples:
            grid = [
                (k, c, q, w, s, z, a, nc)
                for nc in args.noise_cells
                for a in args.route_starts
                for z in args.route_noises
                for k in args.iters
                for c in args.caps
                for q in args.progress
                for w in args.routes
                for s in args.scales
            ]
            for iters, cap, prog, route, scale, noise, start, cells in grid:
                if (route or prog) and not scale:
                    continue  # the route terms act through guidance: scale 0 is off
                if not prog and cap != args.caps[0]:
                    continue  # the cap acts on the progress term only: one row without it
                if not noise and cells != args.noise_cells[0]:
                    continue  # the smoothing acts on the route noise only
                t0 = time.perf_counter()
                guide = GuidanceConfig(
                    scale=float(scale),
                    route=float(route),
                    progress=prog,
                    progress_cap=float(cap) if prog else 0.0,
                    route_noise=float(noise) if route or prog else 0.0,
                    route_noise_cells=float(cells),
                    route_start=float(start) if scale else 0.0,
                    iters=iters,
                    sigmas=tuple(args.sigmas),
                )
                r = evaluate(planner, probs, num_samples=ns, guidance=guide, steps=args.steps,
                             scheduler=args.scheduler)  # fmt: skip
                v = r["valid"]
                row = dict(
                    checkpoint=ck,
                    samples=ns,
                    scale=float(scale),
                    route=float(route),
                    progress=float(prog),
                    progress_cap=guide.progress_cap,
                    route_noise=guide.route_noise,
                    route_noise_cells=guide.route_noise_cells,
                    route_start=guide.route_start,
                    iters=iters,
                    success=float(v.mean()),
                    line_blocked=float(v[blocked].mean()) if blocked.any() else float("nan"),
                    length_ratio=float(r["ratio"][v].mean()) if v.any() else float("nan"),
                )
                rows.append(row)
                print(
                    f"{ck} samples {ns} scale {scale:g} route {route:g} progress {prog:g} "
                    f"cap {guide.progress_cap:g} noise {guide.route_noise:g} "
                    f"cells {guide.route_noise_cells:g} start {guide.route_start:g} "
                    f"iters {iters}: "
                    f"success {row['success']:.3f}, line blocked {row['line_blocked']:.3f}, "
                    f"length ratio {row['length_ratio']:.3f} ({time.perf_counter() - t0:.1f} s)",
                    flush=True,
                )
    meta = dict(
        n=args.n,
        seed=args.seed,
        scheduler=f"{args.scheduler}-{args.steps}",
        inpaint=True,
        sigmas=list(args.sigmas),
    )
    (out / "sweep.json").write_text(json.dumps(dict(**meta, rows=rows), indent=1))
    lines = [
        f"Seed {args.seed}, {args.n} problems, {args.scheduler}-{args.steps} with inpainting, "
        "obstacle cost "
        f"blurred at {', '.join(f'{x:g}' for x in args.sigmas)} px.",
        "",
        "| checkpoint | samples | scale | route | progress | cap | route noise | noise cells "
        "| route start | iters | success | line blocked | length ratio |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['checkpoint']} | {r['samples']} | {r['scale']:g} | {r['route']:g} | "
        f"{r['progress']:g} | {r['progress_cap']:g} | {r['route_noise']:g} | "
        f"{r.get('route_noise_cells', 2.0):g} | {r.get('route_start', 0.0):g} | {r['iters']} | "
        f"{r['success'] * 100:.1f} % | {r['line_blocked'] * 100:.1f} % | {r['length_ratio']:.3f} |"
        for r in rows
    ]
    (out / "sweep.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if args.record:
        from dippest_jax.io.checkpoint import update_metadata

        for ck in args.checkpoint:
            best = best_scale([r for r in rows if r["checkpoint"] == ck])
            update_metadata(
                ck,
                guidance={
                    **{
                        k: best[k]
                        for k in (
                            "scale",
                            "route",
                            "progress",
                            "progress_cap",
                            "route_noise",
                            "route_noise_cells",
                            "route_start",
                            "iters",
                        )
                    },
                    "sigmas": list(args.sigmas),
                },
                guidance_sweep={
                    **meta,
                    **best,
                    "scales": [float(s) for s in args.scales],
                    "routes": [float(w) for w in args.routes],
                    "progress_weights": [float(w) for w in args.progress],
                    "caps": [float(c) for c in args.caps],
                    "route_noises": [float(c) for c in args.route_noises],
                    "route_starts": [float(c) for c in args.route_starts],
                    "noise_cells": [float(c) for c in args.noise_cells],
                    "iters_swept": list(args.iters),
                },
            )
            print(
                f"{ck}: recorded guidance scale {best['scale']:g}, route {best['route']:g}, "
                f"progress {best['progress']:g}, cap {best['progress_cap']:g}, route noise "
                f"{best['route_noise']:g}, route start {best['route_start']:g}, iters "
                f"{best['iters']}, sigmas {args.sigmas}"
            )


def best_scale(rows: list[dict]) -> dict:
    """The row of the highest success at the fewest samples among ``rows`` (one checkpoint's),
    ties broken by the shorter paths, then by the smaller scale, route and progress weight, cap
    route noise and route start, then by the fewer band steps."""
    few = min(r["samples"] for r in rows)
    cand = [r for r in rows if r["samples"] == few]
    ratio = lambda r: r["length_ratio"] if r["length_ratio"] == r["length_ratio"] else 1e9  # noqa: E731
    return min(
        cand,
        key=lambda r: (
            -r["success"],
            ratio(r),
            r["scale"],
            r.get("route", 0.0),
            r.get("progress", 0.0),
            r.get("progress_cap", 0.0),
            r.get("route_noise", 0.0),
            r.get("route_noise_cells", 2.0),
            r.get("route_start", 0.0),
            r.get("iters", 0),
        ),
    )


if __name__ == "__main__":
    main()
