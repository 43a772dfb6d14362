"""Compiled programs kept on disk, so a repeated command skips tracing, lowering and compiling.

JAX's persistent compilation cache keeps compiled programs, but every new process still traces
the Python function (the network, the sampler's loop) and lowers it before it can look one up:
about a second of a CPU ``dippest plan``. :func:`cached_program` compiles a function once for
its arguments' shapes and dtypes and keeps the compiled executable
(``jax.experimental.serialize_executable``); later processes load it and run it at once.

A program is keyed by its name, the static values the caller passes (configs; their ``repr``),
the arguments' tree structure, shapes and dtypes, JAX's version, the backend and its device
kind, the host's processor, and a digest of this package's source files, so editing the code,
upgrading JAX or sharing the folder between machines never loads a stale program. A file that
does not load or whose program fails on its first call, or a backend that cannot serialise its
executables, falls back to compiling. On the CPU an executable that JAX loaded from its
persistent compilation cache serialises without its code (the file loads, and its first call
fails with "Function ... not found"), so ``dippest plan`` leaves that cache off, and every
newly written file is loaded back and run by its first call.
The files are pickles: keep the folder as private as your home directory.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
import platform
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
    host = (platform.machine(), _cpu_flags())
    text = repr(
        (name, parts, jax.__version__, dev.platform, dev.device_kind, host, source_digest())
    )
    return hashlib.sha256(text.encode()).hexdigest()[:40]


@functools.cache
def _cpu_flags() -> str:
    """A digest of the processor's model and feature flags (compiled CPU code depends on them)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor()
    keep = sorted({ln for ln in lines if ln.startswith(("model name", "flags", "Features"))})
    return hashlib.sha256("\n".join(keep).encode()).hexdigest()[:16]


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
    """A function equal to ``jax.jit(fn)`` for arguments shaped like ``args``, compiled at most
    once per program key across processes: its executable is written to
    ``cache_dir/NAME-KEY.jaxexec`` on its first use and loaded from there after. ``static``:
    what ``fn`` closes over that changes its program (configs; keyed by ``repr``);
    ``out_tree``: the tree structure of ``fn``'s result (the kept program returns its leaves).
    Keep the result for later calls of the same shapes: each call of this function reads the
    file again. The first call runs the program as the file holds it; if that fails, the file is
    removed and the program compiled in memory answers instead."""
    from jax.experimental import serialize_executable as se

    f = Path(cache_dir) / f"{name}-{program_key(name, static, shape_key(args))}.jaxexec"
    flat = lambda *a: tuple(jax.tree.leaves(fn(*a)))  # noqa: E731

    def load():
        try:
            return se.deserialize_and_load(*pickle.loads(f.read_bytes()))
        except Exception:  # a truncated or foreign file
            return None

    compiled = None  # the program compiled in this process, if it was
    kept = load() if f.is_file() else None
    if kept is None:
        compiled = jax.jit(flat).lower(*args).compile()
        try:
            _write(f, pickle.dumps(se.serialize(compiled)))
            kept = load()  # the file's program, checked by the first call below
        except (ValueError, NotImplementedError, pickle.PicklingError):
            pass  # this backend cannot serialise the executable: it is kept in memory only
    run, checked = (compiled, True) if kept is None else (kept, False)

    def call(*a):
        nonlocal run, checked, compiled
        if checked:
            return jax.tree.unflatten(out_tree, run(*a))
        try:
            out = jax.block_until_ready(run(*a))
        except jax.errors.JaxRuntimeError:  # a file that loads but does not run (module doc)
            f.unlink(missing_ok=True)
            if compiled is None:
                compiled = jax.jit(flat).lower(*args).compile()
            run = compiled
            out = run(*a)
        checked = True
        return jax.tree.unflatten(out_tree, out)

    return call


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
