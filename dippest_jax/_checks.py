"""Argument checks run outside jit: each raises ``ValueError`` naming the argument.

Shape and dtype checks work on tracers too; value checks (NaN, ranges) run only on concrete
arrays, so calling a checked function inside ``jit`` checks what can be checked at trace time.
"""

from __future__ import annotations

import jax
import numpy as np


def is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def check_array(name: str, x, ndim: int | None = None, shape: tuple | None = None, kind=None):
    """kind: None, "float", "int" or "uint8". ``shape`` entries of None match any size."""
    if not hasattr(x, "shape") or not hasattr(x, "dtype"):
        raise ValueError(f"{name}: expected an array, got {type(x).__name__}")
    if ndim is not None and x.ndim != ndim:
        want = f"rank {ndim}" + (f" {_fmt(shape)}" if shape else "")
        raise ValueError(f"{name}: expected {want}, got shape {tuple(x.shape)}")
    if shape is not None:
        for want, got in zip(shape, x.shape, strict=True):
            if want is not None and want != got:
                raise ValueError(f"{name}: expected shape {_fmt(shape)}, got {tuple(x.shape)}")
    if kind is None:
        return
    dt = np.dtype(x.dtype)
    if kind == "float" and not np.issubdtype(dt, np.floating):
        raise ValueError(f"{name}: expected a float array, got dtype {dt}")
    if kind == "int" and not np.issubdtype(dt, np.integer):
        raise ValueError(f"{name}: expected an integer array, got dtype {dt}")
    if kind == "uint8" and dt != np.uint8:
        raise ValueError(f"{name}: expected dtype uint8, got {dt}")
    if kind == "float" and is_concrete(x) and not np.all(np.isfinite(np.asarray(x))):
        raise ValueError(f"{name}: contains NaN or inf")


def check_range(name: str, x, lo, hi):
    if is_concrete(x):
        a = np.asarray(x)
        if a.size and (a.min() < lo or a.max() > hi):
            raise ValueError(f"{name}: values must lie in [{lo}, {hi}], got [{a.min()}, {a.max()}]")


def check_batch(names: tuple[str, ...], *xs):
    sizes = {n: x.shape[0] for n, x in zip(names, xs, strict=True)}
    if len(set(sizes.values())) > 1:
        raise ValueError(f"batch sizes differ: {sizes}")


def _fmt(shape) -> str:
    return "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
