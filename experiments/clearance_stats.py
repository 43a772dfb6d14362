"""How far training paths keep off obstacles, with and without ``make_problems(clearance=)``.

    python experiments/clearance_stats.py --n 256 --clearance 2 3

Prints, for the plain octile paths and for each clearance, the share of interior path points
next to an obstacle (Euclidean distance transform <= 1 px) and the path length against the
plain path's (mean, 50th / 90th / 99th percentiles), on the same problems.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np


def _lengths(p):
    return np.array(
        [
            np.linalg.norm(np.diff(p["path"][i, : p["n_points"][i]], axis=0), axis=1).sum()
            for i in range(len(p["n_points"]))
        ]
    )


def _adjacent(p):
    out = []
    for i in range(len(p["n_points"])):
        edt = cv2.distanceTransform(p["free"][i].astype(np.uint8), cv2.DIST_L2, 5)
        q = np.round(p["path"][i, 3 : p["n_points"][i] - 3]).astype(int)
        out.append((edt[q[:, 1], q[:, 0]] <= 1.01).mean() if len(q) else 0.0)
    return float(np.mean(out))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--clearance", type=float, nargs="+", default=[2.0])
    args = ap.parse_args(argv)
    from dippest_jax.training.data import make_problems

    plain = make_problems(args.seed, args.n)
    base = _lengths(plain)
    print("| paths | points next to an obstacle | length / plain: mean | p50 / p90 / p99 |")
    print("|---|---|---|---|")
    print(f"| plain | {100 * _adjacent(plain):.1f} % | 1.000 | 1.000 |")
    for c in args.clearance:
        p = make_problems(args.seed, args.n, clearance=c)
        r = _lengths(p) / base
        q = np.percentile(r, [50, 90, 99])
        print(
            f"| clearance {c:g} | {100 * _adjacent(p):.1f} % | {r.mean():.3f} | "
            f"{q[0]:.3f} / {q[1]:.3f} / {q[2]:.3f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
