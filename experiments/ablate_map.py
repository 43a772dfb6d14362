"""Does DiPPeR's path depend on the map? Plan with the map replaced, score on the real one.

    python experiments/ablate_map.py --checkpoint checkpoints/dipper_bw --n 200 --out out/ablate

The held-out problems of ``eval_global.py`` (seed 10**6), DDIM-10 with endpoint inpainting (the
planner's default) and without guidance (which would see the real map: this measures the
network alone), are planned four times with the same start, goal and horizon:

* ``map``: the problem's own map (what ``eval_global.py`` measures);
* ``map, other noise``: the same, with another noise seed: how far the sampler's noise alone
  moves a path (the reference for the distances below);
* ``blank``: an all-free white image: the planner is told nothing about obstacles;
* ``other map``: the map of the next problem in the list: a real map, the wrong one.

Every variant's paths are scored on the problem's real map (``free_masks``), so ``blank`` and
``other map`` measure how often a plan made without the map happens to avoid it. With
``--samples 8`` best-of-8 selection also uses the real map in every variant. ``displacement``
is each path's mean point-to-point distance (px) to the ``map`` path of the same problem and
noise; medians over problems (and the 90th percentile). If the ``blank`` paths succeed about
as often as the ``map`` paths and lie closer to them than the other-noise paths do, the
conditioning image barely steers the sampler. ``--guided`` plans every variant with the
checkpoint's recorded guidance instead (``metadata.guidance``): its obstacle cost sees the
real map in every variant, while the route terms read the fields the network computes from
the conditioning image, so the drop from ``map`` to ``blank`` is what the network's own
reading of the image adds to the guided planner. Writes ``ablate.json``, ``ablate.md`` and
``ablate.png`` (line-blocked problems: ``map`` path red, ``blank`` path orange, on the real
map). CPU: ~70 s at 200 problems with ``--samples 1``, ~9 minutes with ``--samples 1,8``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

VARIANTS = ("map", "map, other noise", "blank", "other map")


def variant_images(free: np.ndarray, name: str) -> tuple[np.ndarray, int]:
    """free [N, H, W] bool -> (uint8 [N, H, W, 3] conditioning images, noise seed) of a variant."""
    from dippest_jax.training.data import to_rgb

    if name not in VARIANTS:
        raise ValueError(f"variant: expected one of {VARIANTS}, got {name!r}")
    if name == "blank":
        src = np.ones_like(free)
    elif name == "other map":
        src = np.roll(free, -1, axis=0)
    else:
        src = free
    return np.stack([to_rgb(f) for f in src]), int(name == "map, other noise")


def displacement(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """paths [N, T, 2] and [N, T, 2] -> [N] mean distance (px) between corresponding points."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim != 3 or a.shape[-1] != 2:
        raise ValueError(
            f"paths: expected two arrays of one shape [N, T, 2], got {a.shape} and {b.shape}"
        )
    return np.linalg.norm(a - b, axis=-1).mean(-1)


def _picture(probs, line, paths_map, paths_blank, n=8):
    import cv2

    from dippest_jax.io.viz import ORANGE, RED, overlay_paths
    from dippest_jax.training.data import to_rgb

    idx = np.flatnonzero(~line)[:n]
    tiles = [
        overlay_paths(
            to_rgb(probs["free"][i]),
            [paths_map[i], paths_blank[i]],
            probs["start"][i],
            probs["goal"][i],
            colors=[RED, ORANGE],
            scale=3,
        )
        for i in idx
    ]
    if not tiles:
        return None
    pic = np.concatenate(tiles, 1)
    cv2.putText(
        pic, "red: planned on the map   orange: on a blank image", (5, 15), 0, 0.5, (0, 0, 255), 1
    )
    return pic


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--checkpoint", default="checkpoints/dipper_bw")
    p.add_argument("--n", type=int, default=200, help="held-out problems")
    p.add_argument("--seed", type=int, default=10**6, help="held-out generator seed")
    p.add_argument("--samples", default="1", help="comma list of num_samples, e.g. 1,8")
    p.add_argument("--out", default="out/ablate")
    p.add_argument(
        "--guided",
        action="store_true",
        help="plan with the checkpoint's recorded guidance (default: unguided, the network alone)",
    )
    p.add_argument(
        "--progress-cap",
        type=float,
        default=None,
        help="with --guided: the cap on the progress term's field gradients in place of the "
        "recorded one (GuidanceConfig.progress_cap; 0 = none)",
    )
    p.add_argument(
        "--route-noise",
        type=float,
        default=None,
        help="with --guided: the per-sample route perturbation in place of the recorded one "
        "(GuidanceConfig.route_noise; 0 = off)",
    )
    p.add_argument(
        "--route-start",
        type=float,
        default=None,
        help="with --guided: the fraction of the reverse process run from each sample's route "
        "in place of the recorded one (GuidanceConfig.route_start; 0 = off)",
    )
    args = p.parse_args(argv)
    for name in ("progress_cap", "route_noise"):
        v = getattr(args, name)
        if v is not None and not (args.guided and 0 <= v < float("inf")):
            p.error(f"--{name.replace('_', '-')}: expected a number >= 0 with --guided, got {v}")
    if args.route_start is not None and not (args.guided and 0 <= args.route_start <= 1):
        p.error(f"--route-start: expected a number in [0, 1] with --guided, got {args.route_start}")
    try:
        samples = [int(s) for s in args.samples.split(",")]
    except ValueError:
        p.error(f"--samples: expected a comma list of integers, got {args.samples!r}")

    from dippest_jax.io.viz import save_png
    from dippest_jax.planning.planner import load_planner
    from dippest_jax.training.data import make_problems
    from dippest_jax.training.evaluate import evaluate, problem_kw, straight_line_free

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    planner = load_planner(args.checkpoint)
    probs = make_problems(args.seed, args.n, **problem_kw(planner))  # the network's map size
    line = straight_line_free(probs["free"], probs["start"], probs["goal"])
    rows, paths = [], {}
    names = ("progress_cap", "route_noise", "route_start")
    given = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    used = dataclasses.replace(planner.guidance, **given)  # what --guided plans with
    for ns in samples:
        for name in VARIANTS:
            images, seed = variant_images(probs["free"], name)
            t0 = time.perf_counter()
            guide = used if args.guided else 0.0
            r = evaluate(planner, probs, images=images, seed=seed, num_samples=ns, guidance=guide)
            s = r["summary"]
            row = dict(
                variant=name,
                num_samples=ns,
                success=s["all"]["success"],
                success_line_free=s["line:free"]["success"],
                success_line_blocked=s["line:blocked"]["success"],
                length_ratio=s["all"]["length_ratio"],
                n_line_free=s["line:free"]["n"],
                n_line_blocked=s["line:blocked"]["n"],
            )
            if ns == 1:
                paths[name] = np.concatenate([np.asarray(b) for b in r["paths"]])
                d = displacement(paths[name], paths["map"])
                row["displacement_px"] = float(np.median(d))
                row["displacement_px_line_blocked"] = float(np.median(d[~line]))
                row["displacement_px_p90"] = float(np.quantile(d, 0.9))
            rows.append(row)
            print(
                f"ns={ns} {name:17s} success {row['success']:.3f} "
                f"(line free {row['success_line_free']:.3f}, blocked "
                f"{row['success_line_blocked']:.3f}) {time.perf_counter() - t0:.1f} s",
                flush=True,
            )
    lines = report(rows)
    (out / "ablate.json").write_text(
        json.dumps(
            dict(
                checkpoint=args.checkpoint,
                n=args.n,
                seed=args.seed,
                guidance=dataclasses.asdict(used) if args.guided else None,
                rows=rows,
            ),
            indent=1,
        )
    )
    (out / "ablate.md").write_text("\n".join(lines) + "\n")
    if "blank" in paths:
        pic = _picture(probs, line, paths["map"], paths["blank"])
        if pic is not None:
            save_png(out / "ablate.png", pic)
    print("\n".join(lines))


def report(rows) -> list[str]:
    lines = [
        "| conditioning image | samples | success | line free | line blocked | length ratio "
        "| displacement from `map` (px, median) | same, line blocked | 90th percentile |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        disp = [
            f"{r[k]:.2f}" if k in r else "-"
            for k in ("displacement_px", "displacement_px_line_blocked", "displacement_px_p90")
        ]
        lines.append(
            f"| {r['variant']} | {r['num_samples']} | {r['success'] * 100:.1f} % | "
            f"{r['success_line_free'] * 100:.1f} % | {r['success_line_blocked'] * 100:.1f} % | "
            f"{r['length_ratio']:.2f} | " + " | ".join(disp) + " |"
        )
    return lines


if __name__ == "__main__":
    main()
