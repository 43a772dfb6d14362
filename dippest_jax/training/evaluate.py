"""Global-planning evaluation on held-out problems with exact optimal paths.

Success (per problem) = every segment of the returned path stays in free pixels (dense
sampling), its first point is within 2 px of the start and its last within 3 px of the goal
(:func:`dippest_jax.planning.validity.score_path`). Length ratio = returned length / optimal octile
length, over successes. Results are broken down by map family, optimal length (< 50, 50-100, > 100)
and whether the straight segment from start to goal is free ("line:free": a planner that ignored the
map would solve these) or blocked ("line:blocked": the path must detour around obstacles).
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from dippest_jax.training.data import FAMILIES, to_rgb
from dippest_jax.training.data.colour import colourise

LENGTH_BINS = (("<50", 0, 50), ("50-100", 50, 100), (">100", 100, np.inf))


def problem_kw(planner) -> dict:
    """``make_problems``' size arguments for the maps ``planner``'s network was trained on: {} for
    the project's 100 px maps; for a network trained on maps of another size (scaled-down
    experiments, ``TrainConfig.map_size``; ``Planner.map_size``, else the network's image size),
    maps of that size with distances scaled as its training's."""
    from dippest_jax.training.train import TrainConfig

    h, w = planner.cfg.layout.image_size
    if h != w:
        raise ValueError(f"planner: expected a square network image, got {h}x{w}")
    m = planner.map_size or h
    buckets = tuple(planner.horizon_buckets) or TrainConfig.buckets
    net = h if h < m else 0
    return TrainConfig(map_size=m, net_size=net, buckets=buckets).problem_kw()


def colour_images(free: np.ndarray, seed: int) -> np.ndarray:
    """free [N, H, W] -> uint8 RGB with floor/obstacle luminance contrast 25-30 % and 3 pads."""
    keys = jax.random.split(jax.random.key(seed), len(free))
    f = jax.jit(jax.vmap(lambda m, k: colourise(m, k, 0.25, 0.30, 3)))
    img = np.asarray(f(free, keys))
    return np.round(img * 255).astype(np.uint8)


def evaluate(planner, problems: dict, images=None, batch: int = 256, seed: int = 0, **plan_kw):
    """Run ``planner.plan`` over ``problems`` (see :func:`dippest_jax.training.data.make_problems`)
    in batches. images: uint8 [N, H, W, 3] (default: the black/white maps). Returns a dict with
    per-problem arrays and a summary."""
    n = len(problems["free"])
    if images is None:
        images = np.stack([to_rgb(f) for f in problems["free"]])
    valid, length, paths = [], [], []
    t0 = time.perf_counter()
    for i in range(0, n, batch):
        sl = slice(i, min(n, i + batch))
        res = planner.plan(
            images[sl],
            problems["start"][sl],
            problems["goal"][sl],
            jax.random.key(seed + i),
            free_masks=problems["free"][sl],
            **plan_kw,
        )
        valid.append(np.asarray(res.valid))
        length.append(np.asarray(res.length))
        paths.append(np.asarray(res.paths))
    wall = time.perf_counter() - t0
    valid = np.concatenate(valid)
    length = np.concatenate(length)
    ratio = length / np.maximum(problems["length"], 1e-6)
    return {
        "valid": valid,
        "ratio": ratio,
        "paths": paths,
        "summary": summarize(valid, ratio, problems),
        "wall_s": wall,
    }


def straight_line_free(free: np.ndarray, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """free [N, H, W] bool, starts/goals [N, 2] pixels -> [N] bool: the straight segment from
    start to goal stays in free pixels (sampled every 1/8 px, each point rounded to its pixel,
    as :func:`dippest_jax.planning.validity.free_points` samples paths)."""
    n, h, w = free.shape
    out = np.zeros(n, bool)
    for i in range(n):
        a, b = np.asarray(starts[i], float), np.asarray(goals[i], float)
        t = np.linspace(0.0, 1.0, int(np.ceil(8 * np.hypot(*(b - a)))) + 2)[:, None]
        p = np.round(a * (1 - t) + b * t).astype(int)
        inside = (p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)
        x, y = np.clip(p[:, 0], 0, w - 1), np.clip(p[:, 1], 0, h - 1)
        out[i] = bool(np.all(inside & free[i][y, x]))
    return out


def summarize(valid, ratio, problems) -> dict:
    def stats(sel):
        ok = valid & sel
        return {
            "n": int(sel.sum()),
            "success": float(ok.sum() / max(sel.sum(), 1)),
            "length_ratio": float(ratio[ok].mean()) if ok.any() else float("nan"),
        }

    out = {"all": stats(np.ones_like(valid))}
    for i, fam in enumerate(FAMILIES):
        out[f"family:{fam}"] = stats(problems["family"] == i)
    for name, lo, hi in LENGTH_BINS:
        out[f"length:{name}"] = stats((problems["length"] >= lo) & (problems["length"] < hi))
    line = straight_line_free(problems["free"], problems["start"], problems["goal"])
    out["line:free"] = stats(line)
    out["line:blocked"] = stats(~line)
    return out


def paired_table(results) -> list[str]:
    """Markdown rows comparing every later checkpoint with the first, setting by setting, on the
    same problems: how many only one of them solved, and the length ratios where both did."""
    first = results[0]["checkpoint"] if results else None
    setting = lambda r: (r["maps"], r["scheduler"], r["inpaint"], r["num_samples"])
    base = {setting(r): r for r in results if r["checkpoint"] == first}
    rows = []
    for r in results:
        a = base.get(setting(r))
        if r["checkpoint"] == first or a is None:
            continue
        va, vb = np.asarray(a["valid"]), np.asarray(r["valid"])
        both = va & vb
        ra = np.asarray([x for x, v in zip(a["ratio"], both, strict=True) if v], float)
        rb = np.asarray([x for x, v in zip(r["ratio"], both, strict=True) if v], float)
        if not len(ra):
            continue
        rows.append(
            f"| {Path(first).name} vs {Path(r['checkpoint']).name} | {r['maps']} | "
            f"{r['scheduler']} | {r['inpaint']} | {r['num_samples']} | {int((va & ~vb).sum())} | "
            f"{int((vb & ~va).sum())} | {int(both.sum())} | {np.median(ra):.3f} / "
            f"{np.median(rb):.3f} | {ra.mean():.3f} / {rb.mean():.3f} | "
            f"{np.mean(rb < ra) * 100:.0f} % |"
        )
    if not rows:
        return []
    head = [
        "",
        "Paired, on the same problems (first checkpoint vs each other one):",
        "",
        "| checkpoints | maps | scheduler | inpaint | samples | only first solved | only other "
        "solved | both solved | median length ratio, both solved | mean, both solved "
        "| other shorter |",
        "|---" * 11 + "|",
    ]
    return head + rows
