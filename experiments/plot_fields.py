r"""Draw what a network with propagated fields (``LocalConfig.propagate``) makes of a map.

    python experiments/plot_fields.py --checkpoint out/cpu50p/model --out docs/route_fields.png

For ``--n`` held-out problems of each ``--family`` (seed 1,000,000, drawn at the network's map
size) one row of three pictures: the map with the planned path (DDIM-10, 1 sample, the
checkpoint's recorded guidance unless ``--guidance``; red valid, orange not) and the exact
shortest path (grey); the network's field to the goal (dark near the goal); and its route
valley d_start + d_goal - min (``diffusion.guidance.route_cost``: dark along the route the
network computed, which the route guidance draws the path to).

``--score N`` instead checks the network's own route on N problems of ``--seed`` (all
families): from the start's cell it steps to the neighbouring cell of least field to the goal
until no neighbour is lower, and counts the route clean where it ends next to the goal's cell
and at most 5 % of its cell centres fall on obstacle pixels. Prints the clean fraction by
family and writes it to ``--out`` as JSON:

    python experiments/plot_fields.py --checkpoint checkpoints/dipper_wave --score 200 \
        --seed 3000000 --out out/fields_score.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def heat(field: np.ndarray, size: int, vmax: float) -> np.ndarray:
    """[h, w] -> an RGB uint8 picture size x size, 0 dark, vmax and above bright."""
    import cv2

    v = np.clip(field / vmax, 0.0, 1.0)
    u8 = np.round(v * 255).astype(np.uint8)
    big = cv2.resize(u8, (size, size), interpolation=cv2.INTER_NEAREST)
    return cv2.cvtColor(cv2.applyColorMap(big, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)


def field_route(dg: np.ndarray, start: np.ndarray) -> np.ndarray:
    """dg [h, w] a field to the goal, start (x, y) int cell -> [n, 2] cells (x, y): steepest
    descent over the 8 neighbours until none is lower."""
    h, w = dg.shape
    c, route = np.asarray(start, int), [np.asarray(start, int)]
    for _ in range(4 * (h + w)):
        ys, xs = slice(max(c[1] - 1, 0), c[1] + 2), slice(max(c[0] - 1, 0), c[0] + 2)
        win = dg[ys, xs]
        k = np.unravel_index(np.argmin(win), win.shape)
        nxt = np.array([xs.start + k[1], ys.start + k[0]])
        if dg[nxt[1], nxt[0]] >= dg[c[1], c[0]]:
            break
        c = nxt
        route.append(c)
    return np.stack(route)


def score_routes(planner, probs) -> dict:
    """The fraction of problems whose field route (:func:`field_route`) is clean, by family."""
    import jax.numpy as jnp

    from dippest_jax import model as M
    from dippest_jax.model.api import endpoint_cells
    from dippest_jax.planning.planner import prepare_images
    from dippest_jax.training.data import FAMILIES, to_rgb

    cfg = planner.cfg
    h, w = probs["free"].shape[1:]
    s = M.pixels_to_net(cfg, jnp.asarray(probs["start"]), (h, w))
    g = M.pixels_to_net(cfg, jnp.asarray(probs["goal"]), (h, w))
    img = prepare_images(cfg, jnp.asarray(np.stack([to_rgb(f) for f in probs["free"]])))
    _, _, fields = M.encode_problem(cfg, planner.params, img, s, g, with_fields=True)
    fields = np.asarray(fields)
    fh, fw = fields.shape[1:3]
    ends = np.asarray(endpoint_cells(cfg, s, g, fh, fw))  # where the wavefronts start
    clean = []
    for i in range(len(fields)):
        route = field_route(fields[i, ..., 1], ends[i, 0])
        reached = np.abs(route[-1] - ends[i, 1]).max() <= 1
        px = np.clip(np.round((route + 0.5) * (w / fw) - 0.5), 0, w - 1).astype(int)
        on_obstacle = 1.0 - probs["free"][i][px[:, 1], px[:, 0]].mean()
        clean.append(bool(reached and on_obstacle <= 0.05))
    clean, fam = np.asarray(clean), np.asarray(probs["family"])
    out = {"all": float(clean.mean())}
    for k, name in enumerate(FAMILIES):
        if (fam == k).any():
            out[name] = float(clean[fam == k].mean())
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="a checkpoint with LocalConfig.propagate")
    p.add_argument("--family", nargs="+", default=["maze", "rooms"], help="map families, rows")
    p.add_argument("--n", type=int, default=2, help="problems per family")
    p.add_argument("--seed", type=int, default=10**6, help="generator seed (held-out)")
    p.add_argument(
        "--guidance", type=float, default=None, help="guidance scale (default: recorded)"
    )
    p.add_argument("--score", type=int, default=0, help="check the field's route on N problems")
    p.add_argument("--out", default="out/route_fields.png")
    args = p.parse_args(argv)
    if args.n < 1:
        p.error(f"--n: expected at least 1, got {args.n}")
    if args.score < 0:
        p.error(f"--score: expected a problem count >= 0, got {args.score}")

    import jax
    import jax.numpy as jnp

    from dippest_jax import model as M
    from dippest_jax.diffusion.guidance import route_cost
    from dippest_jax.io.viz import ORANGE, RED, overlay_paths, save_png
    from dippest_jax.planning.planner import load_planner, prepare_images
    from dippest_jax.training.data import FAMILIES, make_problems, to_rgb
    from dippest_jax.training.evaluate import problem_kw

    bad = sorted(set(args.family) - set(FAMILIES))
    if bad:
        p.error(f"--family: expected names from {FAMILIES}, got {bad}")
    planner = load_planner(args.checkpoint)
    cfg = planner.cfg
    if cfg.local is None or not cfg.local.propagate:
        p.error(f"--checkpoint: {args.checkpoint} has no propagated fields (model.local.propagate)")
    if args.score:
        import json

        probs = make_problems(args.seed, args.score, **problem_kw(planner))
        res = dict(checkpoint=args.checkpoint, seed=args.seed, n=args.score,
                   clean=score_routes(planner, probs))  # fmt: skip
        print("clean field routes: " + ", ".join(f"{k} {v:.1%}" for k, v in res["clean"].items()))
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=1))
        return
    rows = []
    for fam in args.family:
        probs = make_problems(args.seed, args.n, families=(fam,), **problem_kw(planner))
        imgs = np.stack([to_rgb(f) for f in probs["free"]])
        res = planner.plan(imgs, probs["start"], probs["goal"], jax.random.key(0), num_samples=1,
                           free_masks=probs["free"], guidance=args.guidance)  # fmt: skip
        h, w = probs["free"].shape[1:]
        s_net = M.pixels_to_net(cfg, jnp.asarray(probs["start"]), (h, w))
        g_net = M.pixels_to_net(cfg, jnp.asarray(probs["goal"]), (h, w))
        img = prepare_images(cfg, jnp.asarray(imgs))  # encode_problem reads it as the planner
        _, fmap, fields = M.encode_problem(cfg, planner.params, img, s_net, g_net, with_fields=True)
        for i in range(args.n):
            ok = bool(res.valid[i])
            pic = overlay_paths(
                imgs[i],
                [probs["path"][i, : probs["n_points"][i]], np.asarray(res.paths[i])],
                probs["start"][i],
                probs["goal"][i],
                colors=[(150, 150, 150), RED if ok else ORANGE],
                scale=3,
            )
            size = pic.shape[0]
            valley = np.asarray(route_cost(fmap[i], fmap.shape[1:3]))
            rows.append(
                np.concatenate(
                    [pic, heat(np.asarray(fields[i, ..., 1]), size, 3.0), heat(valley, size, 1.0)],
                    axis=1,
                )
            )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_png(out, np.concatenate(rows, axis=0))
    print(f"{len(rows)} rows -> {out}")


if __name__ == "__main__":
    main()
