"""``dippest plan``: a global path on a map image, drawn on it."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from dippest_jax.cli._args import EXAMPLE_MAP, GUIDANCE_HELP, nonneg_float, point


def run(args) -> int:
    import jax
    import numpy as np

    from dippest_jax.diffusion.guidance import GuidanceConfig
    from dippest_jax.io.viz import ORANGE, RED, load_rgb, overlay_paths, save_png
    from dippest_jax.planning.planner import load_planner
    from dippest_jax.planning.validity import default_free_masks, diagnose_problem

    if args.image is None:
        image_path = EXAMPLE_MAP
        ex = json.loads(EXAMPLE_MAP.with_suffix(".json").read_text())
        start = tuple(args.start or ex["start"])
        goal = tuple(args.goal or ex["goal"])
    else:
        image_path = Path(args.image)
        if args.start is None or args.goal is None:
            print("error: --start and --goal are required with an IMAGE", file=sys.stderr)
            return 2
        start, goal = args.start, args.goal
    image = load_rgb(image_path)
    from dippest_jax.cli import program_dir

    planner = load_planner(args.checkpoint, program_cache=program_dir())
    t0 = time.perf_counter()
    res = planner.plan(
        image[None],
        np.asarray([start], np.float32),
        np.asarray([goal], np.float32),
        jax.random.key(args.seed),
        scheduler=args.scheduler,
        steps=args.steps,
        num_samples=args.samples,
        horizon=args.horizon,
        inpaint=args.inpaint,
        guidance=args.guidance,
    )
    # index on the host: indexing a device array compiles a small program per shape
    path = np.asarray(res.paths)[0]
    valid = bool(np.asarray(res.valid)[0])
    length = float(np.asarray(res.length)[0])
    dt = time.perf_counter() - t0
    why = None
    if not valid:  # on the occupancy the planner scored on
        ends = (np.asarray([start], np.float32), np.asarray([goal], np.float32))
        free = default_free_masks(planner.cfg, image[None], *ends)[0]
        why = diagnose_problem(free, start, goal)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_png(out, overlay_paths(image, [path], start, goal, colors=[RED if valid else ORANGE]))
    record = {
        "image": str(image_path),
        "checkpoint": planner.source,
        "start": list(start),
        "goal": list(goal),
        "scheduler": args.scheduler,
        "steps": args.steps,
        "num_samples": args.samples,
        "guidance": planner.guidance.scale if args.guidance is None else args.guidance,
        "route": planner.guidance.route,
        "progress": planner.guidance.progress,
        "progress_cap": planner.guidance.progress_cap,
        "route_noise": planner.guidance.route_noise,
        "route_start": planner.guidance.route_start,
        "band_steps": planner.guidance.iters,
        "valid": valid,
        "diagnosis": why,
        "length_px": length,
        "path": path.round(3).tolist(),
    }
    if args.json:
        Path(args.json).write_text(json.dumps(record, indent=1) + "\n")
    terms = [f"{k} {record[k]:g}" for k in ("route", "progress") if record[k]]
    if record["progress"] and record["progress_cap"]:
        terms.append(f"cap {record['progress_cap']:g}")
    if record["route_noise"] and args.samples > 1:
        terms.append(f"route noise {record['route_noise']:g}")
    if record["route_start"] and record["guidance"]:
        terms.append(f"route start {record['route_start']:g}")
    if planner.guidance.iters != GuidanceConfig.iters:
        terms.append(f"{planner.guidance.iters} band steps")
    terms = ", ".join(terms)
    print(
        f"{'valid' if valid else 'INVALID'} path, {len(path)} points, length "
        f"{record['length_px']:.1f} px, {args.scheduler}-{args.steps} x{args.samples}"
        + (f", guidance {record['guidance']:g}" if record["guidance"] else "")
        + (f" ({terms})" if record["guidance"] and terms else "")
        + f" ({dt:.2f} s incl. compile) -> {out}"
    )
    if why:
        print(f"  {why}")
    return 0


def add_parser(sub) -> None:
    pl = sub.add_parser("plan", help="plan a global path on a map image and write an overlay PNG")
    pl.add_argument("image", nargs="?", help="map image (white = free); default: bundled example")
    pl.add_argument("--start", type=point, help="start pixel 'x,y' (x = column, y = row)")
    pl.add_argument("--goal", type=point, help="goal pixel 'x,y'")
    pl.add_argument("--out", default="out/plan.png", help="overlay PNG (default: out/plan.png)")
    pl.add_argument("--json", help="also write the path and its scores as JSON")
    pl.add_argument("--checkpoint", help="checkpoint folder (default: the shipped checkpoint)")
    pl.add_argument(
        "--scheduler",
        choices=("ddim", "ddpm", "dpm++2m"),
        default="ddim",
        help="the step rule (dippest_jax.diffusion.solvers; default ddim)",
    )
    pl.add_argument("--steps", type=int, default=10, help="denoising steps (default 10)")
    pl.add_argument("--samples", type=int, default=8, help="samples, best valid kept (default 8)")
    pl.add_argument("--horizon", type=int, help="path points T, a multiple of 8 (default: auto)")
    no_pin = "do not pin the path's endpoints while sampling (pinned by default)"
    pl.add_argument("--no-inpaint", dest="inpaint", action="store_false", help=no_pin)
    pl.add_argument(
        "--guidance",
        type=nonneg_float,
        default=None,
        help=GUIDANCE_HELP + "; default: the checkpoint's recommendation (off where it has none)",
    )
    pl.add_argument("--seed", type=int, default=0)
    # its compiled program is kept whole (io.programs), so JAX's persistent compilation cache
    # stays off: a program loaded from there does not serialise with its code on the CPU
    pl.set_defaults(func=run, jax_cache=False)
