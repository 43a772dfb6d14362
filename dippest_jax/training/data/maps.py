"""Random 100x100 occupancy maps from several structurally different families (numpy, seeded).

A map is ``free [H, W] bool`` (True = free, drawn white). Families:

* ``rects``: random axis-aligned rectangles of random size and count;
* ``discs``: random discs;
* ``maze``: a perfect maze carved by randomised depth-first search on a coarse cell grid, with
  random corridor width and wall thickness, a few extra walls knocked out;
* ``rooms``: recursive division into rooms by walls with door gaps;
* ``blobs``: thresholded smoothed noise (cave-like).

Every generator takes a ``numpy.random.Generator`` so a map is reproducible from its seed.
"""

from __future__ import annotations

import cv2
import numpy as np

FAMILIES = ("rects", "discs", "maze", "rooms", "blobs")
SIZE = 100


def _rects(rng, n):
    free = np.ones((n, n), bool)
    for _ in range(rng.integers(4, 16)):
        w, h = rng.integers(4, 22, size=2)
        x, y = rng.integers(0, n - 2, size=2)
        free[y : y + h, x : x + w] = False
    return free


def _discs(rng, n):
    img = np.full((n, n), 255, np.uint8)
    for _ in range(rng.integers(5, 18)):
        c = tuple(int(v) for v in rng.integers(0, n, size=2))
        cv2.circle(img, c, int(rng.integers(3, 12)), 0, -1)
    return img > 127


def _maze(rng, n):
    cell = int(rng.integers(9, 17))  # corridor pitch in px
    wall = int(rng.integers(2, max(3, cell // 3) + 1))
    gh = gw = max(2, n // cell)
    seen = np.zeros((gh, gw), bool)
    free = np.zeros((n, n), bool)
    off = (n - gh * cell) // 2

    def carve(cy, cx):
        y0, x0 = off + cy * cell + wall // 2, off + cx * cell + wall // 2
        free[y0 : y0 + cell - wall, x0 : x0 + cell - wall] = True

    def knock(a, b):
        (y1, x1), (y2, x2) = a, b
        ya, xa = off + min(y1, y2) * cell + wall // 2, off + min(x1, x2) * cell + wall // 2
        if y1 == y2:
            free[ya : ya + cell - wall, xa : xa + 2 * cell - wall] = True
        else:
            free[ya : ya + 2 * cell - wall, xa : xa + cell - wall] = True

    stack = [(int(rng.integers(gh)), int(rng.integers(gw)))]
    seen[stack[0]] = True
    carve(*stack[0])
    while stack:
        cy, cx = stack[-1]
        nbrs = [
            (cy + dy, cx + dx)
            for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0))
            if 0 <= cy + dy < gh and 0 <= cx + dx < gw and not seen[cy + dy, cx + dx]
        ]
        if not nbrs:
            stack.pop()
            continue
        nxt = nbrs[rng.integers(len(nbrs))]
        seen[nxt] = True
        carve(*nxt)
        knock((cy, cx), nxt)
        stack.append(nxt)
    for _ in range(rng.integers(0, 4)):  # loops make several routes
        cy, cx = int(rng.integers(gh - 1)), int(rng.integers(gw - 1))
        knock((cy, cx), (cy + 1, cx) if rng.random() < 0.5 else (cy, cx + 1))
    return free


def _rooms(rng, n):
    free = np.ones((n, n), bool)
    t = int(rng.integers(2, 4))
    door = int(rng.integers(7, 13))

    def split(y0, y1, x0, x1, depth):
        h, w = y1 - y0, x1 - x0
        if depth == 0 or max(h, w) < 2 * door + 4:
            return
        if w >= h:
            x = int(rng.integers(x0 + door // 2 + 2, x1 - door // 2 - 2))
            free[y0:y1, x : x + t] = False
            d = int(rng.integers(y0, max(y0 + 1, y1 - door)))
            free[d : d + door, x : x + t] = True
            split(y0, y1, x0, x, depth - 1)
            split(y0, y1, x + t, x1, depth - 1)
        else:
            y = int(rng.integers(y0 + door // 2 + 2, y1 - door // 2 - 2))
            free[y : y + t, x0:x1] = False
            d = int(rng.integers(x0, max(x0 + 1, x1 - door)))
            free[y : y + t, d : d + door] = True
            split(y0, y, x0, x1, depth - 1)
            split(y + t, y1, x0, x1, depth - 1)

    split(0, n, 0, n, int(rng.integers(2, 5)))
    return free


def _blobs(rng, n):
    noise = rng.random((n // 4, n // 4)).astype(np.float32)
    smooth = cv2.resize(noise, (n, n), interpolation=cv2.INTER_CUBIC)
    smooth = cv2.GaussianBlur(smooth, (0, 0), float(rng.uniform(2.0, 4.0)))
    q = np.quantile(smooth, rng.uniform(0.2, 0.4))  # obstacle fraction 20-40 %
    return smooth > q


_GEN = {"rects": _rects, "discs": _discs, "maze": _maze, "rooms": _rooms, "blobs": _blobs}


def make_map(family: str, rng: np.random.Generator, size: int = SIZE) -> np.ndarray:
    """-> free [size, size] bool."""
    if family not in _GEN:
        raise ValueError(f"family: expected one of {FAMILIES}, got {family!r}")
    return _GEN[family](rng, size)


def to_rgb(free: np.ndarray) -> np.ndarray:
    """free [H, W] bool -> [H, W, 3] uint8, white free, black obstacles."""
    return np.repeat(np.where(free, 255, 0).astype(np.uint8)[..., None], 3, axis=-1)
