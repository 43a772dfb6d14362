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


def load_rgb(path) -> np.ndarray:
    """An image file -> [H, W, 3] uint8 RGB."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"image: could not read {path} as an image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
