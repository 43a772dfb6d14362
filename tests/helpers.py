"""Helpers the test modules share."""

import numpy as np


def random_problem(rng, b, t=16, size=100):
    img = rng.uniform(size=(b, size, size, 3)).astype(np.float32)
    start = rng.uniform(-1, 1, (b, 2)).astype(np.float32)
    goal = rng.uniform(-1, 1, (b, 2)).astype(np.float32)
    x = rng.normal(size=(b, t, 2)).astype(np.float32)
    k = rng.integers(0, 100, size=(b,)).astype(np.int32)
    return img, start, goal, x, k
