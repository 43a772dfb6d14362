"""Pictures: path overlays on map images (OpenCV, host side)."""

from __future__ import annotations

import cv2
import numpy as np

RED, GREEN, BLUE, ORANGE = (230, 40, 40), (40, 180, 60), (40, 90, 230), (250, 150, 20)


def overlay_paths(
    image_u8: np.ndarray,
    paths,
    start=None,
    goal=None,
    colors=None,
    scale: int | None = None,
    thickness: int = 2,
) -> np.ndarray:
    """image [H, W, 3] uint8 RGB; paths: list of [T, 2] pixel paths (x = column, y = row) ->
    an RGB uint8 picture upscaled by ``scale`` (default: to ~600 px) with the paths drawn,
    start as a green dot and goal as a blue ring."""
    img = np.asarray(image_u8, np.uint8)
    h, w = img.shape[:2]
    scale = scale or max(1, 600 // max(h, w))
    big = cv2.resize(img, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    big = np.ascontiguousarray(big)
    to_px = lambda p: (np.asarray(p, np.float64) + 0.5) * scale
    colors = colors or [RED] * len(paths)
    for path, color in zip(paths, colors, strict=True):
        pts = np.round(to_px(path)).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(big, [pts], False, color, thickness, cv2.LINE_AA)
    r = max(3, scale)
    if start is not None:
        cv2.circle(big, tuple(np.round(to_px(start)).astype(int)), r, GREEN, -1, cv2.LINE_AA)
    if goal is not None:
        cv2.circle(big, tuple(np.round(to_px(goal)).astype(int)), r, BLUE, 2, cv2.LINE_AA)
    return big


def save_png(path, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2BGR)):
        raise OSError(f"out: could not write {path}")


def frame_sheet(frames, n: int = 4) -> np.ndarray:
    """``n`` of a video's RGB frames [F, H, W, 3], evenly spaced, one above the other."""
    idx = np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int)
    return np.concatenate([frames[i] for i in idx], axis=0)


def load_rgb(path) -> np.ndarray:
    """An image file -> [H, W, 3] uint8 RGB."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"image: could not read {path} as an image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def bar_chart(title: str, groups, series: dict, ylabel: str = "success (%)", w: int = 720,
              h: int = 420) -> np.ndarray:  # fmt: skip
    """Grouped bars with 95 % interval whiskers, as an RGB uint8 picture. ``groups``: the x-axis
    labels; ``series``: {name: [(value, low, high) in 0-1 per group]} (NaN: no bar); each
    group's bars carry the series' values in percent."""
    img = np.full((h, w, 3), 255, np.uint8)
    x0, y0, x1, y1 = 60, 50, w - 20, h - 60
    py = lambda v: int(round(y1 - (y1 - y0) * v))
    font = cv2.FONT_HERSHEY_SIMPLEX
    for f in (0.0, 0.25, 0.5, 0.75, 1.0):
        cv2.line(img, (x0, py(f)), (x1, py(f)), (225, 225, 225), 1)
        cv2.putText(img, f"{100 * f:.0f}", (x0 - 34, py(f) + 4), font, 0.4, (0, 0, 0), 1)
    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 0, 0), 1)
    cv2.putText(img, title, (x0, 30), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (x0 + 4, y0 + 14), font, 0.4, (90, 90, 90), 1, cv2.LINE_AA)
    palette = [BLUE, ORANGE, GREEN, RED, (140, 60, 180), (90, 90, 90)]
    n_g, n_s = max(1, len(groups)), max(1, len(series))
    gw = (x1 - x0) / n_g
    bw = 0.8 * gw / n_s
    for gi, label in enumerate(groups):
        gx = x0 + gi * gw + 0.1 * gw
        for si, vals in enumerate(series.values()):
            v, lo, hi = vals[gi]
            if not np.isfinite(v):
                continue
            c = palette[si % len(palette)]
            a, b = int(gx + si * bw), int(gx + (si + 1) * bw) - 2
            cv2.rectangle(img, (a, py(v)), (b, y1), c, -1)
            m = (a + b) // 2
            if np.isfinite(lo) and np.isfinite(hi):
                cv2.line(img, (m, py(lo)), (m, py(hi)), (0, 0, 0), 1)
                cv2.line(img, (m - 4, py(lo)), (m + 4, py(lo)), (0, 0, 0), 1)
                cv2.line(img, (m - 4, py(hi)), (m + 4, py(hi)), (0, 0, 0), 1)
        (tw, _), _ = cv2.getTextSize(str(label), font, 0.4, 1)
        cv2.putText(img, str(label), (int(x0 + (gi + 0.5) * gw - tw / 2), y1 + 18), font, 0.4,
                    (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    for si, name in enumerate(series):
        c = palette[si % len(palette)]
        x = x0 + 10 + 150 * si
        cv2.rectangle(img, (x, h - 30), (x + 12, h - 18), c, -1)
        cv2.putText(img, str(name), (x + 18, h - 19), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return img
