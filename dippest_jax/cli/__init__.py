"""``dippest`` command line: plan on a map image, run DiPPeST on footage, render an episode
video, evaluate in simulation, convert, train. One module per command
(``dippest_jax.cli.plan``, ...).

Compiled programs are kept in JAX's persistent compilation cache, so a repeated command skips
most of its compiling: ``$DIPPEST_CACHE_DIR``, else ``$XDG_CACHE_HOME/dippest-jax/jax``, else
``~/.cache/dippest-jax/jax``; ``DIPPEST_CACHE_DIR=off`` turns it off. ``dippest plan`` instead
keeps its whole compiled program there (``programs/``, :mod:`dippest_jax.io.programs`), so it
skips tracing and lowering too."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from dippest_jax.cli import convert, eval_sim, local, plan, train, video
from dippest_jax.cli._args import EXAMPLE_MAP

__all__ = ["EXAMPLE_MAP", "build_parser", "cache_dir", "main", "program_dir"]
CACHE_ENV = "DIPPEST_CACHE_DIR"


def cache_dir() -> Path | None:
    """The persistent compilation cache's folder (None: off), as the module docstring says."""
    v = os.environ.get(CACHE_ENV)
    if v is not None:
        return None if v.strip().lower() in ("", "off", "none", "0") else Path(v).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "dippest-jax" / "jax"


def program_dir() -> Path | None:
    """The folder of compiled programs (:mod:`dippest_jax.io.programs`): ``programs`` inside
    :func:`cache_dir` (None when the cache is off)."""
    d = cache_dir()
    return None if d is None else d / "programs"


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir`, keeping every program;
    a cache the calling program already configured is left as it is (unless
    ``$DIPPEST_CACHE_DIR`` is set)."""
    d = cache_dir()
    if d is None:
        return None
    import jax

    current = jax.config.jax_compilation_cache_dir
    if current and CACHE_ENV not in os.environ:  # the embedding program chose one: keep it
        return Path(current)
    d.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return d


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dippest",
        description=__doc__.split("\n\n")[0],
        epilog=f"Compiled programs are cached in {cache_dir() or '(off)'}, and dippest plan's "
        f"executables in its programs/ folder (${CACHE_ENV} moves the cache; {CACHE_ENV}=off "
        "turns it off).",
    )
    sub = p.add_subparsers(dest="command", required=True)
    for cmd in (plan, convert, local, video, train, eval_sim):
        cmd.add_parser(sub)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "jax_cache", True):
        enable_compilation_cache()
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
