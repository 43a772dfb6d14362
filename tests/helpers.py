"""Helpers the test modules share."""

import numpy as np

# the tiny two-level network of the local-feature tests (make_config's keyword arguments)
TINY_NET = dict(width=16, blocks=(1, 1, 1, 1), down_dims=(16, 32), kernel_size=3, step_embed_dim=16)


def random_problem(rng, b, t=16, size=100):
    img = rng.uniform(size=(b, size, size, 3)).astype(np.float32)
    start = rng.uniform(-1, 1, (b, 2)).astype(np.float32)
    goal = rng.uniform(-1, 1, (b, 2)).astype(np.float32)
    x = rng.normal(size=(b, t, 2)).astype(np.float32)
    k = rng.integers(0, 100, size=(b,)).astype(np.int32)
    return img, start, goal, x, k
