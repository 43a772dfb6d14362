"""Global-planning evaluation of DiPPeR checkpoints on held-out generator problems.

    python experiments/eval_global.py --checkpoint checkpoints/dipper_bw --n 1000 --out out/eval

Held-out problems come from ``make_problems(seed=--seed)``, a seed never used for training
(training uses seeds 0 and 1), with the planner's default horizon unless --horizon. Runs DDPM-100
and DDIM-2/5/10/20, with and without endpoint inpainting, num_samples 1 and 8 (``--quick``:
DDIM-10 only), and the colourised maps (floor/obstacle contrast 25-30 %, three colour pads).
Summaries are broken down by map family, optimal length and whether the straight start-goal
segment is free (``line:free`` / ``line:blocked``, see ``dippest_jax.training.evaluate``).
``--steps``: DDPM-100 and DDIM-2/5/10/20 with inpainting only, 1 and 8 samples (quality against
denoising steps), then the colourised maps. Writes
``eval.json`` (summaries, and each problem's validity and length ratio for paired comparisons),
``eval.md`` and a contact sheet ``contact_sheet.png`` of successes and failures (DDIM-10,
1 sample). ``--guidance S`` runs everything with obstacle-cost guidance of scale S
(:mod:`dippest_jax.diffusion.guidance`, an extension of the paper's sampler; 30 is the shipped
checkpoints' tuned value); without it each checkpoint plans with the guidance it records
(``Planner.guidance``; ``dipper_wave`` records one, the paper-design checkpoints none).
``--image-input floor`` reads the images as a network with ``LayoutConfig.image_input="floor"``
does (floor-relative luminance), whatever the checkpoint records: a network trained on
black-and-white maps only, read so, is already a floor-input network.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from dippest_jax.training.evaluate import paired_table

STEP_TABLE = (("ddpm", 100), ("ddim", 2), ("ddim", 5), ("ddim", 10), ("ddim", 20))


def settings(quick: bool, steps: bool = False):
    if steps:  # quality against denoising steps: inpainting, 1 and 8 samples
        return [(sch, st, True, ns) for sch, st in STEP_TABLE for ns in (1, 8)]
    if quick:
        return [(s, 10, inp, ns) for s in ("ddim",) for inp in (False, True) for ns in (1, 8)]
    out = []
    for sch, st in (("ddim", 10), ("ddim", 2), ("ddim", 5), ("ddim", 20), ("ddpm", 100)):
        for inpaint in (False, True):
            for ns in (1, 8):
                out.append((sch, st, inpaint, ns))
    return out


def per_problem(r) -> dict:
    """Each problem's validity and length ratio (None where invalid), for paired comparisons."""
    return {
        "valid": [bool(v) for v in r["valid"]],
        "ratio": [
            round(float(x), 4) if v else None for v, x in zip(r["valid"], r["ratio"], strict=True)
        ],
    }


def contact_sheet(problems, paths, valid, n_each=8):
    import cv2

    from dippest_jax.io.viz import ORANGE, RED, overlay_paths
    from dippest_jax.training.data import to_rgb

    size = problems["free"].shape[1] * 3
    blank = np.full((size, size, 3), 255, np.uint8)
    rows = []
    for want in (True, False):  # top row successes, bottom row failures
        tiles = [
            overlay_paths(
                to_rgb(problems["free"][i]),
                [paths[i]],
                problems["start"][i],
                problems["goal"][i],
                colors=[RED if want else ORANGE],
                scale=3,
            )
            for i in np.flatnonzero(valid == want)[:n_each]
        ]
        rows.append(np.concatenate(tiles + [blank] * (n_each - len(tiles)), 1))
    sheet = np.concatenate(rows, 0)
    cv2.putText(sheet, "top: successes   bottom: failures", (5, 15), 0, 0.5, (0, 0, 255), 1)
    return sheet


def with_image_input(planner, image_input: str):
    """``planner`` whose network reads its images as ``image_input`` (the weights unchanged)."""
    layout = dataclasses.replace(planner.cfg.layout, image_input=image_input)
    return dataclasses.replace(planner, cfg=planner.cfg.replace(layout=layout))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--checkpoint", nargs="+", default=["checkpoints/dipper_bw"])
    p.add_argument("--n", type=int, default=1000, help="held-out problems")
    p.add_argument("--seed", type=int, default=10**6, help="held-out generator seed")
    p.add_argument("--horizon", default=None, help="int, 'max', or default (auto)")
    p.add_argument("--quick", action="store_true")
    p.add_argument(
        "--steps",
        action="store_true",
        help="quality against denoising steps: DDPM-100 and DDIM-2, 5, 10, 20 with inpainting, "
        "1 and 8 samples (instead of the --quick or full settings)",
    )
    p.add_argument(
        "--guidance",
        type=float,
        default=None,
        help="obstacle-cost guidance scale for every run (dippest_jax.diffusion.guidance; 0 = "
        "off; default: each checkpoint's recommendation, off where it records none)",
    )
    p.add_argument(
        "--spread",
        type=float,
        nargs="+",
        default=None,
        help="factors of the guidance scale for a problem's samples, cycled "
        "(GuidanceConfig.spread; e.g. 1 0.4: every other sample at 0.4 of the scale)",
    )
    p.add_argument(
        "--route",
        type=float,
        default=None,
        help="weight of the route valley in the guidance (GuidanceConfig.route; networks with "
        "propagated fields, model.LocalConfig.propagate)",
    )
    p.add_argument(
        "--progress",
        type=float,
        default=None,
        help="weight of the waypoints' progress along the route in the guidance "
        "(GuidanceConfig.progress; networks with propagated fields)",
    )
    p.add_argument(
        "--progress-cap",
        type=float,
        default=None,
        help="the cap on the progress term's field gradients (GuidanceConfig.progress_cap; "
        "0 = none)",
    )
    p.add_argument(
        "--route-noise",
        type=float,
        default=None,
        help="the per-sample route perturbation (GuidanceConfig.route_noise; 0 = every sample "
        "the network's own fields)",
    )
    p.add_argument(
        "--route-start",
        type=float,
        default=None,
        help="the fraction of the reverse process run from each sample's route "
        "(GuidanceConfig.route_start; 0 = every sample from noise)",
    )
    p.add_argument(
        "--image-input",
        choices=("rgb", "floor"),
        default=None,
        help="what the encoder sees of the image (model.LayoutConfig.image_input); default: what "
        "each checkpoint records",
    )
    p.add_argument("--out", default="out/eval")
    args = p.parse_args(argv)
    if args.guidance is not None and not 0 <= args.guidance < float("inf"):
        p.error(f"--guidance: expected a finite number >= 0, got {args.guidance}")
    if args.route is not None and not 0 <= args.route < float("inf"):
        p.error(f"--route: expected a finite number >= 0, got {args.route}")
    if args.progress is not None and not 0 <= args.progress < float("inf"):
        p.error(f"--progress: expected a finite number >= 0, got {args.progress}")
    if args.progress_cap is not None and not 0 <= args.progress_cap < float("inf"):
        p.error(f"--progress-cap: expected a finite number >= 0, got {args.progress_cap}")
    if args.route_noise is not None and not 0 <= args.route_noise < float("inf"):
        p.error(f"--route-noise: expected a finite number >= 0, got {args.route_noise}")
    if args.route_start is not None and not 0 <= args.route_start <= 1:
        p.error(f"--route-start: expected a number in [0, 1], got {args.route_start}")
    if args.spread is not None and not all(0 <= f < float("inf") for f in args.spread):
        p.error(f"--spread: expected finite numbers >= 0, got {args.spread}")

    from dippest_jax.diffusion.guidance import GuidanceConfig
    from dippest_jax.io.viz import save_png
    from dippest_jax.planning.planner import load_planner
    from dippest_jax.training.data import make_problems
    from dippest_jax.training.evaluate import colour_images, evaluate, problem_kw

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    horizon = int(args.horizon) if args.horizon and args.horizon.isdigit() else args.horizon
    t0 = time.perf_counter()
    # maps of the size the networks were trained on (problem_kw: {} for 100 px)
    planners = {ck: load_planner(ck) for ck in args.checkpoint}
    if args.image_input is not None:
        planners = {ck: with_image_input(pl, args.image_input) for ck, pl in planners.items()}
    kws = {ck: problem_kw(pl) for ck, pl in planners.items()}
    if any(kw != kws[args.checkpoint[0]] for kw in kws.values()):
        p.error(f"--checkpoint: expected networks trained on one map size, got {kws}")
    probs = make_problems(args.seed, args.n, **kws[args.checkpoint[0]])
    print(f"{args.n} held-out problems in {time.perf_counter() - t0:.1f} s", flush=True)
    colour = colour_images(probs["free"], args.seed)
    results, lines = [], []
    for ck in args.checkpoint:
        planner = planners[ck]
        guide = planner.guidance if args.guidance is None else GuidanceConfig(scale=args.guidance)
        given = dict(
            spread=None if args.spread is None else tuple(args.spread),
            route=args.route,
            progress=args.progress,
            progress_cap=args.progress_cap,
            route_noise=args.route_noise,
            route_start=args.route_start,
        )
        guide = dataclasses.replace(guide, **{k: v for k, v in given.items() if v is not None})
        scale = guide.scale
        for sch, st, inpaint, ns in settings(args.quick, args.steps):
            r = evaluate(
                planner,
                probs,
                scheduler=sch,
                steps=st,
                num_samples=ns,
                inpaint=inpaint,
                horizon=horizon,
                guidance=guide,
            )
            results.append(
                dict(
                    checkpoint=ck,
                    maps="bw",
                    scheduler=f"{sch}-{st}",
                    inpaint=inpaint,
                    num_samples=ns,
                    guidance=scale,
                    summary=r["summary"],
                    wall_s=r["wall_s"],
                    **per_problem(r),
                )
            )
            a = r["summary"]["all"]
            print(
                f"{ck} bw {sch}-{st} inpaint={inpaint} ns={ns}: success {a['success']:.3f} "
                f"ratio {a['length_ratio']:.3f} ({r['wall_s']:.1f} s)",
                flush=True,
            )
            if (sch, st, inpaint, ns) == ("ddim", 10, True, 1) and ck == args.checkpoint[0]:
                sheet = contact_sheet(probs, np.concatenate(r["paths"]), r["valid"])
                if sheet is not None:
                    save_png(out / "contact_sheet.png", sheet)
        for ns in (1, 8):
            r = evaluate(
                planner,
                probs,
                images=colour,
                scheduler="ddim",
                steps=10,
                num_samples=ns,
                horizon=horizon,
                inpaint=True,
                guidance=guide,
            )
            results.append(
                dict(
                    checkpoint=ck,
                    maps="colour",
                    scheduler="ddim-10",
                    inpaint=True,
                    num_samples=ns,
                    guidance=scale,
                    summary=r["summary"],
                    wall_s=r["wall_s"],
                    **per_problem(r),
                )
            )
            a = r["summary"]["all"]
            print(f"{ck} colour ddim-10 ns={ns}: success {a['success']:.3f}", flush=True)
    (out / "eval.json").write_text(
        json.dumps(
            {
                "n": args.n,
                "seed": args.seed,
                "guidance": args.guidance,
                "route": args.route,
                "progress": args.progress,
                "image_input": args.image_input,
                "spread": args.spread,
                "results": results,
            },
            indent=1,
        )
    )
    keys = list(results[0]["summary"]) if results else []
    lines.append("| checkpoint | maps | scheduler | inpaint | samples | " + " | ".join(keys) + " |")
    lines.append("|---" * (5 + len(keys)) + "|")
    for r in results:
        cells = [
            f"{r['summary'][k]['success'] * 100:.1f} % / {r['summary'][k]['length_ratio']:.2f}"
            for k in keys
        ]
        lines.append(
            f"| {Path(r['checkpoint']).name} | {r['maps']} | {r['scheduler']} | "
            f"{r['inpaint']} | {r['num_samples']} | " + " | ".join(cells) + " |"
        )
    lines += paired_table(results)
    (out / "eval.md").write_text(
        "Cells: success / mean length ratio (successes).\n\n" + "\n".join(lines) + "\n"
    )
    print("\n".join(lines))


if __name__ == "__main__":
    main()
