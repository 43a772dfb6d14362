r"""Draw every sample of a few held-out problems under several guidance settings.

    python experiments/plot_samples.py --checkpoint checkpoints/dipper_wave \
        --problems 84 87 128 --out docs/samples_guidance.png

One row per setting, one column per problem (``--problems``: indices into ``--n`` problems of
``--seed``, drawn at the network's map size): the map with the ``--samples`` samples (DDIM-10,
inpainting; red valid, orange not) over the exact shortest path (grey). The rows are the
checkpoint's recorded guidance with the route noise off and the progress cap off
(``GuidanceConfig.route_noise`` = 0, ``progress_cap`` = 0), with the cap, with the route noise
too, and as recorded (with ``route_start``: every sample from its route); all rows use the same
keys.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--checkpoint", default="checkpoints/dipper_wave")
    p.add_argument("--problems", type=int, nargs="+", default=[84, 87, 128])
    p.add_argument("--n", type=int, default=200, help="problems drawn (the indices' range)")
    p.add_argument("--seed", type=int, default=10**6, help="generator seed (held-out)")
    p.add_argument("--samples", type=int, default=8)
    p.add_argument("--out", default="out/samples_guidance.png")
    args = p.parse_args(argv)
    if any(not 0 <= i < args.n for i in args.problems):
        p.error(f"--problems: expected indices in [0, {args.n}), got {args.problems}")
    if args.samples < 1:
        p.error(f"--samples: expected at least 1, got {args.samples}")

    import cv2
    import jax

    from dippest_jax.io.viz import ORANGE, RED, overlay_paths, save_png
    from dippest_jax.planning.planner import load_planner
    from dippest_jax.training.data import make_problems, to_rgb
    from dippest_jax.training.evaluate import problem_kw

    planner = load_planner(args.checkpoint)
    probs = make_problems(args.seed, args.n, **problem_kw(planner))
    sel = {k: np.asarray(v)[args.problems] for k, v in probs.items()}
    images = np.stack([to_rgb(f) for f in sel["free"]])
    g = planner.guidance
    rows = (
        ("no cap, no route noise", dataclasses.replace(g, progress_cap=0.0, route_noise=0.0)),
        ("progress cap", dataclasses.replace(g, route_noise=0.0)),
        ("cap and route noise", dataclasses.replace(g, route_start=0.0)),
        ("route start (recorded)", g),
    )
    grey = (150, 150, 150)
    tiles = []
    for name, guide in rows:
        res = planner.plan(
            images, sel["start"], sel["goal"], jax.random.key(0), free_masks=sel["free"],
            num_samples=args.samples, guidance=guide,
        )  # fmt: skip
        row = []
        for i in range(len(args.problems)):
            opt = sel["path"][i][: sel["n_points"][i]]
            samples = [np.asarray(res.samples[i, k]) for k in range(args.samples)]
            ok = np.asarray(res.sample_valid[i])
            colors = [grey] + [RED if v else ORANGE for v in ok]
            t = overlay_paths(images[i], [opt] + samples, sel["start"][i], sel["goal"][i],
                              colors=colors, scale=3, thickness=1)  # fmt: skip
            label = f"{name}: {int(ok.sum())}/{args.samples} valid"
            cv2.putText(t, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 200), 1)
            row.append(t)
        tiles.append(np.concatenate(row, 1))
        print(f"{name}: valid samples per problem {np.asarray(res.sample_valid).sum(1).tolist()}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_png(out, np.concatenate(tiles, 0))
    print(f"-> {out}")


if __name__ == "__main__":
    main()
