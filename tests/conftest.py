import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# One persistent compilation cache for the whole test session (and the subprocesses it starts):
# tests that compile the same program again (resume, data-parallel, repeated fixtures) load it.
# It starts empty in every run of the suite, so no stale entries carry over, and the run that made
# it removes it at the end (pytest_unconfigure below); one named by the environment is kept.
_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="dippest-jax-cache-")
# the command line's caches (compiled and traced programs) in the same place, not in ~/.cache
os.environ.setdefault("DIPPEST_CACHE_DIR", os.environ["JAX_COMPILATION_CACHE_DIR"])
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
# XLA with most optimisations off (here and in the subprocesses): the programs compute the same
# thing, and the suite's time is mostly compiling (on the 2-core CPU the suite runs ~15 % faster;
# the optimised programs are the benchmarks' business). JAX_DISABLE_MOST_OPTIMIZATIONS=0 turns
# them back on.
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dippest_jax import model as M  # noqa: E402


@pytest.fixture(scope="session")
def tiny():
    cfg = M.tiny_config()
    return cfg, M.init_params(cfg, jax.random.key(0))


@pytest.fixture(scope="session")
def one_level():
    """A second tiny network, of one U-Net level (``tiny``'s has two): for the tests in which the
    global and the local plans come from different checkpoints."""
    cfg = M.make_config(
        width=16, blocks=(1, 1, 1, 1), down_dims=(16,), kernel_size=3, step_embed_dim=16
    )
    return cfg, M.init_params(cfg, jax.random.key(3))


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def pytest_addoption(parser):
    parser.addoption(
        "--slow",
        action="store_true",
        help="also run the tests marked slow: larger variants of faster tests (~12 min more)",
    )


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: a larger variant of a faster test (run with --slow)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--slow"):
        return
    skip = pytest.mark.skip(reason="a larger variant of a faster test: run with --slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


def pytest_unconfigure(config):
    # the controlling process only (xdist's workers carry ``workerinput``): it made the folder
    if _OWN_CACHE and not hasattr(config, "workerinput"):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
