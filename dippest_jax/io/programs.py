"""Traced programs kept on disk (``jax.export``), so a repeated command skips tracing as well as
compiling.

JAX's persistent compilation cache keeps compiled programs, but every new process still traces
the Python function (the network, the sampler's loop) before it can look one up: about a second
of a CPU ``dippest plan``. :func:`cached_program` exports (traces and serialises) a function once
for its arguments' shapes and dtypes, and later processes load the serialised program instead
of tracing; compiling it then hits the compilation cache.

A program is keyed by its name, the static values the caller passes (configs; their ``repr``),
the arguments' tree structure, shapes and dtypes, JAX's version, the backend, and a digest of
this package's source files, so editing the code or upgrading JAX never loads a stale program.
Needs ``flatbuffers`` (a dependency); without it, or for a file that does not load, the function
is traced as usual.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
from pathlib import Path

import jax

PACKAGE = Path(__file__).resolve().parents[1]


@functools.cache
def source_digest() -> str:
    """sha256 of every ``.py`` file of the package (path and contents)."""
    h = hashlib.sha256()
    for f in sorted(PACKAGE.rglob("*.py")):
        h.update(str(f.relative_to(PACKAGE)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def program_key(name: str, *parts) -> str:
    """The cache key of a program: ``name``, ``parts`` (by ``repr``), JAX's version, the default
    backend and the package's source digest."""
    dev = jax.devices()[0]
    text = repr((name, parts, jax.__version__, dev.platform, dev.device_kind, source_digest()))
    return hashlib.sha256(text.encode()).hexdigest()[:40]


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def shape_key(args) -> tuple:
    """What of ``args`` a traced program depends on: its tree structure, shapes and dtypes."""
    leaves = [(tuple(a.shape), str(a.dtype)) for a in jax.tree.leaves(args)]
    return (str(jax.tree.structure(args)), tuple(leaves))


def cached_program(cache_dir, name: str, static, fn, args: tuple, out_tree):
    """A jitted function equal to ``fn`` for arguments shaped like ``args``, traced at most once
    per program key across processes: exported to ``cache_dir/NAME-KEY.jaxexport`` on its
    first use and loaded from there after. ``static``: what ``fn`` closes over that changes its
    program (configs; keyed by ``repr``); ``out_tree``: the tree structure of ``fn``'s result
    (a loaded program returns its leaves). Keep the result for later calls of the same shapes:
    each call of this function reads the file again."""
    flat = jax.jit(lambda *a: tuple(jax.tree.leaves(fn(*a))))
    try:
        import flatbuffers  # noqa: F401  (jax.export serialises with it)
        from jax import export
    except ImportError:
        return jax.jit(fn)
    f = Path(cache_dir) / f"{name}-{program_key(name, static, shape_key(args))}.jaxexport"
    ex = None
    if f.is_file():
        try:
            ex = export.deserialize(bytearray(f.read_bytes()))
        except Exception:  # a truncated or foreign file: trace again and overwrite it
            ex = None
    if ex is None:
        specs = jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), args)
        ex = export.export(flat)(*specs)
        _write(f, bytes(ex.serialize()))
    call = jax.jit(ex.call)
    return lambda *a: jax.tree.unflatten(out_tree, call(*a))


def cached_json(cache_dir, name: str, static, make):
    """``make()`` (a JSON-able value), computed at most once per key across processes and kept
    in ``cache_dir/NAME-KEY.json``."""
    f = Path(cache_dir) / f"{name}-{program_key(name, static)}.json"
    if f.is_file():
        try:
            return json.loads(f.read_text())
        except ValueError:
            pass
    value = make()
    _write(f, json.dumps(value).encode())
    return value
