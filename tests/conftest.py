import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dippest_jax import model as M  # noqa: E402


@pytest.fixture(scope="session")
def tiny():
    cfg = M.tiny_config()
    return cfg, M.init_params(cfg, jax.random.key(0))


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def random_problem(rng, b, t=16, size=100):
    img = rng.uniform(size=(b, size, size, 3)).astype(np.float32)
    start = rng.uniform(-1, 1, (b, 2)).astype(np.float32)
    goal = rng.uniform(-1, 1, (b, 2)).astype(np.float32)
    x = rng.normal(size=(b, t, 2)).astype(np.float32)
    k = rng.integers(0, 100, size=(b,)).astype(np.int32)
    return img, start, goal, x, k
