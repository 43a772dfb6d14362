"""How much of a map's layout reaches DiPPeR's U-Net: linear probes on the image encoder.

    python experiments/probe_encoder.py --checkpoint checkpoints/dipper_bw --n 12000 \
        --random-init --out out/probe

The U-Net sees the map only through the encoder's feature vector (``EncoderConfig.pool``; the
paper's global average pool gives one number per channel). This script encodes maps of the
training generator (seed 2,000,000, never used for training) and fits ridge regressions (lambda
picked on a validation split) from features to the map's obstacle occupancy on a coarse grid
(``--grid`` x ``--grid`` cells, each the fraction of obstacle pixels in its block):

* ``pooled``: the vector the U-Net is conditioned on;
* ``map``: the encoder's last feature map, flattened (4 x 4 x channels), before the pooling;
* ``pooled, random init`` (``--random-init``): the same pooled vector from a randomly
  initialised encoder of the same architecture, the control for what training added.

Scores on the held-out 20 % of maps: R^2 per family about that family's mean occupancy (0 = the
probe knows no more than which family the map is), cell accuracy (occupancy > 0.5 on both
sides), and the same for the predictor that knows only the family. A probe that cannot recover
where the obstacles are from ``pooled`` bounds what a linear read-out of the U-Net's
conditioning can know of them. Writes ``probe.json``, ``probe.md`` and ``probe.png`` (rows: maps,
true occupancy, the ``pooled`` and ``map`` reconstructions). CPU: ~2 minutes for 12,000 maps.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

RIDGE_LAMBDAS = tuple(10.0**k for k in range(-2, 6))


def occupancy_grid(free: np.ndarray, grid: int) -> np.ndarray:
    """free [N, H, W] bool -> [N, grid * grid] obstacle fraction per block (H, W multiples of
    grid)."""
    n, h, w = free.shape
    if h % grid or w % grid:
        raise ValueError(f"grid: expected a divisor of the map size {h}x{w}, got {grid}")
    occ = (~free).astype(np.float32).reshape(n, grid, h // grid, grid, w // grid)
    return occ.mean(axis=(2, 4)).reshape(n, grid * grid)


def fit_ridge(x: np.ndarray, y: np.ndarray, lam: float):
    """Ridge regression on standardised features -> (mean, scale, weights [D + 1, K])."""
    mu, sd = x.mean(0), x.std(0) + 1e-6
    z = np.concatenate([(x - mu) / sd, np.ones((len(x), 1), np.float32)], 1).astype(np.float64)
    reg = lam * np.eye(z.shape[1])
    reg[-1, -1] = 0.0  # no penalty on the intercept
    w = np.linalg.solve(z.T @ z + reg, z.T @ y.astype(np.float64))
    return mu, sd, w


def predict_ridge(model, x: np.ndarray) -> np.ndarray:
    mu, sd, w = model
    z = np.concatenate([(x - mu) / sd, np.ones((len(x), 1), np.float32)], 1)
    return z @ w


def r2(y: np.ndarray, pred: np.ndarray, mean: np.ndarray) -> float:
    """1 - SSE / SS about the training mean (0 = the baseline, 1 = exact)."""
    return float(1.0 - ((y - pred) ** 2).sum() / max(((y - mean) ** 2).sum(), 1e-12))


def fit_probe(x_tr, y_tr, x_va, y_va, lambdas=RIDGE_LAMBDAS):
    """Ridge with the lambda that does best on the validation split -> (model, lambda)."""
    mean = y_tr.mean(0)
    best = None
    for lam in lambdas:
        m = fit_ridge(x_tr, y_tr, lam)
        score = r2(y_va, predict_ridge(m, x_va), mean)
        if best is None or score > best[0]:
            best = (score, m, lam)
    return best[1], best[2]


def _maps(seed: int, n: int):
    from dippest_jax.training.data.dataset import _draw
    from dippest_jax.training.data.maps import FAMILIES

    draws = [_draw(seed, i, FAMILIES) for i in range(n)]
    return np.stack([d[1] for d in draws]), np.array([d[0] for d in draws]), FAMILIES


def _encode(cfg, params, free: np.ndarray, batch: int = 250):
    """-> (pooled [N, out_dim], feature map [N, h * w * C]) of the checkpoint's encoder."""
    import jax

    from dippest_jax.model.networks import ResNetEncoder

    enc = ResNetEncoder(cfg.encoder)
    last = f"layer{len(cfg.encoder.blocks)}_{cfg.encoder.blocks[-1] - 1}"

    @jax.jit
    def run(img):
        out, state = enc.apply(
            {"params": params["encoder"]},
            img,
            capture_intermediates=lambda mdl, _: mdl.name == last,
        )
        fmap = state["intermediates"][last]["__call__"][0]
        return out, fmap.reshape(fmap.shape[0], -1)

    pooled, fmaps = [], []
    for i in range(0, len(free), batch):
        img = np.repeat(free[i : i + batch, :, :, None], 3, -1).astype(np.float32)
        p, f = run(img)
        pooled.append(np.asarray(p))
        fmaps.append(np.asarray(f))
    return np.concatenate(pooled), np.concatenate(fmaps)


def _picture(path, free, y, preds, grid, n=8):
    """Rows: map, true occupancy grid, one row per probe's reconstruction."""
    import cv2

    s = free.shape[1]
    up = lambda g: np.kron(g.reshape(grid, grid), np.ones((s // grid, s // grid)))
    rows = [[np.where(free[i], 255, 0) for i in range(n)]]
    rows.append([255 * (1 - up(y[i])) for i in range(n)])
    for p in preds:
        rows.append([255 * (1 - np.clip(up(p[i]), 0, 1)) for i in range(n)])
    pad = 4
    h, w = len(rows) * (s + pad), n * (s + pad)
    canvas = np.full((h, w), 128, np.uint8)
    for r, row in enumerate(rows):
        for c, img in enumerate(row):
            canvas[r * (s + pad) : r * (s + pad) + s, c * (s + pad) : c * (s + pad) + s] = img
    if not cv2.imwrite(str(path), canvas):
        raise OSError(f"could not write {path}")


def main(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: shipped)")
    p.add_argument("--n", type=int, default=6000, help="maps: 70 %% fit, 10 %% lambda, 20 %% test")
    p.add_argument("--grid", type=int, default=10, help="occupancy grid cells per side")
    p.add_argument("--seed", type=int, default=2_000_000, help="map generator seed")
    p.add_argument("--out", default="out/probe")
    p.add_argument(
        "--random-init", action="store_true", help="also probe a randomly initialised encoder"
    )
    args = p.parse_args(argv)
    if args.n < 50:
        p.error(f"--n: expected at least 50 maps, got {args.n}")

    import jax

    from dippest_jax.io import checkpoint
    from dippest_jax.planning.planner import DEFAULT_CHECKPOINT

    ck = args.checkpoint or DEFAULT_CHECKPOINT
    cfg, params = checkpoint.load(ck)
    if cfg.encoder is None:
        p.error(f"--checkpoint: {ck} has no image encoder")
    t0 = time.time()
    free, fam, families = _maps(args.seed, args.n)
    print(f"{args.n} maps in {time.time() - t0:.1f} s", flush=True)
    t0 = time.time()
    feats = dict(zip(("pooled", "map"), _encode(cfg, params, free), strict=True))
    if args.random_init:
        from dippest_jax.model import init_params

        rnd = init_params(cfg, jax.random.key(0))
        feats["pooled, random init"] = _encode(cfg, rnd, free)[0]
    print(f"encoded in {time.time() - t0:.1f} s", flush=True)
    y = occupancy_grid(free, args.grid)
    n_tr, n_va = int(0.7 * args.n), int(0.1 * args.n)
    tr, va, te = slice(0, n_tr), slice(n_tr, n_tr + n_va), slice(n_tr + n_va, None)
    root = Path(__file__).resolve().parents[1]
    src = Path(ck).resolve()
    src = src.relative_to(root) if src.is_relative_to(root) else src
    res = {"checkpoint": str(src), "pool": cfg.encoder.pool, "grid": args.grid, "n": args.n}
    res["seed"] = args.seed
    res["features"], preds = {}, []
    fam_mean = {i: y[tr][fam[tr] == i].mean(0) for i in range(len(families))}
    for name, x in feats.items():
        model, lam = fit_probe(x[tr], y[tr], x[va], y[va])
        pred = predict_ridge(model, x[te])
        preds.append(pred)
        res["features"][name] = {
            "dim": int(x.shape[1]),
            "lambda": lam,
            **probe_scores(y[te], pred, fam[te], families, y[tr].mean(0), fam_mean),
        }
    # the predictor that knows the family and nothing else: each cell's family mean
    base = np.stack([fam_mean[i] for i in fam[te]])
    res["family_mean"] = probe_scores(y[te], base, fam[te], families, y[tr].mean(0), fam_mean)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "probe.json").write_text(json.dumps(res, indent=1))
    lines = report(res, families, n_te=args.n - n_tr - n_va)
    (out / "probe.md").write_text("\n".join(lines) + "\n")
    _picture(out / "probe.png", free[te], y[te], preds[:2], args.grid)
    print("\n".join(lines))
    print(f"wrote {out}/probe.json, probe.md, probe.png (rows: map, truth, pooled, map)")


def probe_scores(y, pred, fam, families, mean, fam_mean) -> dict:
    """R^2 about the overall training mean, and per family R^2 about that family's training mean
    (``r2_within``: what is known of *where* beyond which family the map is) and cell accuracy
    (occupancy > 0.5 on both sides)."""
    by = {}
    for i, name in enumerate(families):
        m = fam == i
        if m.any():
            by[name] = {
                "r2_within": r2(y[m], pred[m], fam_mean[i]),
                "acc": float(((pred[m] > 0.5) == (y[m] > 0.5)).mean()),
            }
    return {
        "r2": r2(y, pred, mean),
        "acc": float(((pred > 0.5) == (y > 0.5)).mean()),
        "by_family": by,
    }


def report(res: dict, families, n_te: int) -> list[str]:
    g = res["grid"]
    lines = [
        f"Ridge probes of `{res['checkpoint']}`'s encoder ({res['pool']} pool) -> {g}x{g} "
        f"obstacle occupancy, {n_te} held-out maps (seed {res['seed']}). Cells: R^2 about the "
        "family's mean occupancy (0 = knows only the family) / cell accuracy; 'all': R^2 about "
        "the overall mean / accuracy.",
        "",
        "| feature | dim | all | " + " | ".join(families) + " |",
        "|---|---:|---|" + "---|" * len(families),
    ]
    rows = [(k, str(v["dim"]), v) for k, v in res["features"].items()]
    rows.append(("family mean only", "-", res["family_mean"]))
    for name, dim, r in rows:
        cells = [
            f"{r['by_family'][f]['r2_within']:.2f} / {100 * r['by_family'][f]['acc']:.0f} %"
            for f in families
            if f in r["by_family"]
        ]
        lines.append(
            f"| {name} | {dim} | {r['r2']:.2f} / {100 * r['acc']:.0f} % | "
            + " | ".join(cells)
            + " |"
        )
    return lines


if __name__ == "__main__":
    main()
