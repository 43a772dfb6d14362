"""Held-out success against training steps and training time, from runs' ``loss.jsonl``.

    python experiments/plot_training.py RUN_DIR [RUN_DIR ...] --labels a b --out docs/x.png

Each run folder (``dippest train --run-dir``) logs ``val_success`` records (``TrainConfig.
val_every``) beside its loss records; a record's training time is that of the loss record at
or before its step, a resumed run's times continuing from its previous run's. Writes the PNG
(success against steps, and against seconds of training) and prints a markdown table (the PNG
is drawn with OpenCV) of every validation point.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np


def read_run(run: Path) -> list[dict]:
    """-> the run's validation points, each with its step, training time and summary values."""
    recs = [json.loads(line) for line in (run / "loss.jsonl").read_text().splitlines() if line]
    # a resumed run (``--max-wall-s`` then the same command again) logs its own training time
    # from 0: its times continue from the last one logged before it
    walls, offset, last = {}, 0.0, 0.0
    for r in recs:
        if "wall_s" in r:
            if r["wall_s"] + offset < last:
                offset = last
            last = r["wall_s"] + offset
            walls[r["step"]] = last
    out = []
    for r in recs:
        if "val_success" not in r:
            continue
        before = [s for s in walls if s <= r["step"]]
        wall = walls[max(before)] if before else 0.0
        if out and out[-1]["step"] == r["step"]:
            continue
        out.append({**r, "wall_s": wall})
    return out


COLOURS = [(200, 80, 0), (0, 120, 230), (40, 160, 40), (160, 0, 160), (0, 0, 200)]  # BGR


def _panel(runs, key: str, xlabel: str, w: int = 460, h: int = 320):
    """One panel: success (0-1) against ``key`` for every run, as a BGR image."""
    img = np.full((h, w, 3), 255, np.uint8)
    x0, y0, x1, y1 = 50, 30, w - 15, h - 45
    xmax = max([q[key] for _, pts in runs for q in pts] + [1]) * 1.05
    px = lambda v: int(x0 + (x1 - x0) * v / xmax)
    py = lambda v: int(y1 - (y1 - y0) * v)
    for f in (0.0, 0.25, 0.5, 0.75, 1.0):
        cv2.line(img, (x0, py(f)), (x1, py(f)), (225, 225, 225), 1)
        cv2.putText(img, f"{f:.2f}", (8, py(f) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
    for f in (0.0, 0.5, 1.0):
        v = xmax / 1.05 * f
        cv2.putText(
            img, f"{v:.0f}", (px(v) - 10, y1 + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1
        )
    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 0, 0), 1)
    cv2.putText(img, xlabel, (x0 + 120, h - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    for i, (label, pts) in enumerate(runs):
        c = COLOURS[i % len(COLOURS)]
        xy = np.array([(px(q[key]), py(q["val_success"])) for q in pts], np.int32)
        if len(xy):
            cv2.polylines(img, [xy], False, c, 2)
            for p in xy:
                cv2.circle(img, tuple(int(v) for v in p), 3, c, -1)
        cv2.putText(img, label, (x0 + 8, y0 + 16 + 16 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, c, 1)
    return img


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--labels", nargs="+")
    p.add_argument("--out", default="out/training.png")
    p.add_argument("--title", default="held-out success (DDIM-10, 1 sample)")
    args = p.parse_args(argv)
    labels = args.labels or [r.name for r in args.runs]
    if len(labels) != len(args.runs):
        p.error("--labels: give one label per run")

    panels = [("training steps", "step"), ("seconds of training", "wall_s")]
    runs = []
    print("| run | step | training s | success | line blocked | length ratio |")
    print("|---|---|---|---|---|---|")
    for run, label in zip(args.runs, labels, strict=True):
        pts = read_run(run)
        runs.append((label, pts))
        for q in pts:
            print(
                f"| {label} | {q['step']} | {q['wall_s']:.0f} | {100 * q['val_success']:.1f} % | "
                f"{100 * q['val_line_blocked']:.1f} % | {q['val_length_ratio']:.2f} |"
            )
    img = np.concatenate([_panel(runs, key, name) for name, key in panels], axis=1)
    cv2.putText(img, args.title, (10, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), img)
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
