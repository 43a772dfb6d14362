"""The flags every maintained benchmark and evaluation shares, and what each records about its
run. Run the scripts from the repository root after ``pip install -e .``; this module is found
beside them (Python puts a script's own folder on its path)."""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import re
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


# the step rules a benchmark's method name may start with, longest first: "ddim10", "ddpm100",
# "dpm++2m-5", "ddim-trailing4" (dippest_jax.diffusion.solvers.SOLVERS)
METHOD_RULES = ("ddim-trailing", "dpm++2m-", "ddim", "ddpm")


def parse_method(name: str):
    """A method name -> (scheduler, steps): a step rule and its step count ("ddim3", "ddpm100",
    "dpm++2m-7", "ddim-trailing4", "ddim-rho3-2": DDIM on a power grid, rho 3, 2 steps,
    "ddim-rho2-t90-2": the same from t = 90, rho 2); None
    for a name of another form."""
    m = re.fullmatch(r"(ddim-rho(\d+(?:\.\d+)?)(?:-t\d+)?)-(\d+)", name)
    if m and float(m.group(2)) >= 1 and int(m.group(3)) >= 1:
        return m.group(1), int(m.group(3))
    for prefix in METHOD_RULES:
        rest = name[len(prefix) :]
        if name.startswith(prefix) and rest.isdigit() and int(rest) >= 1:
            return prefix.rstrip("-"), int(rest)
    return None


def median_time(fn, reps: int) -> float:
    """Median seconds of ``reps`` synchronised calls of ``fn`` after a warm-up (compile) call."""
    import jax

    jax.block_until_ready(fn())
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def add_common_args(p: argparse.ArgumentParser, out: str, reps: int = 10, budget: float = 300.0):
    """--checkpoint, --reps, --budget and --out (the JSON file a run writes)."""
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (default: the shipped)")
    p.add_argument("--reps", type=int, default=reps, help="at most this many timed repeats")
    p.add_argument(
        "--budget", type=float, default=budget, help="seconds after which no new case starts"
    )
    p.add_argument("--out", default=out, help=f"JSON file of the run (default {out})")


def _auto_or_int(v: str):
    return v if v == "auto" else int(v)


def add_exec_args(p: argparse.ArgumentParser) -> None:
    """The execution choices of ``dippest_jax.exec.ExecConfig`` (the same result up to float
    rounding; "auto" resolves from the backend and the call's size)."""
    g = p.add_argument_group("execution (dippest_jax.exec.ExecConfig; the same numbers)")
    g.add_argument(
        "--conv",
        default="auto",
        choices=("auto", "xla", "matmul", "pallas"),
        help="the U-Net's 1-D convolutions, or the whole step in fused Pallas kernels (GPU)",
    )
    g.add_argument(
        "--encoder-conv",
        default="auto",
        choices=("auto", "xla", "matmul"),
        help="the image encoder's 2-D convolutions",
    )
    g.add_argument(
        "--tracker",
        default="auto",
        choices=("auto", "jax", "pallas"),
        help="Lucas-Kanade tracking in XLA or as one Pallas kernel (GPU)",
    )
    g.add_argument(
        "--dtype",
        default=None,
        choices=("float32", "bfloat16"),
        help="the networks' compute dtype (default: the checkpoint's)",
    )
    g.add_argument("--unroll", type=int, default=1, help="the denoising scan's unroll factor")
    g.add_argument(
        "--band-unroll",
        default="auto",
        type=_auto_or_int,
        help="the guidance's band-step loop's unroll factor ('auto': 16 on a GPU, else 1)",
    )
    g.add_argument(
        "--band-impl",
        default="auto",
        choices=("auto", "xla", "pallas"),
        help="the guidance's band steps as XLA loops or one Pallas kernel a path (GPU)",
    )
    g.add_argument(
        "--wave-check",
        default="auto",
        type=_auto_or_int,
        help="the wavefront's early stop, checked every this many sweeps (0: all sweeps, one a "
        "scan step; the same fields either way; 'auto': 8)",
    )
    g.add_argument(
        "--wave-impl",
        default="auto",
        choices=("auto", "xla", "pallas"),
        help="the wavefront's sweeps as XLA passes or one Pallas kernel a map (GPU; the same "
        "fields)",
    )
    g.add_argument(
        "--film-in-loop",
        action="store_true",
        help="compute FiLM vectors inside the loop instead of before it",
    )
    g.add_argument(
        "--kernels",
        default="",
        help="the fused step's launch W:C[:S[:SPLIT[:MIN]]] (KernelConfig.parse; conv pallas)",
    )
    g.add_argument(
        "--no-fused-tail",
        action="store_true",
        help="the fused loop's update in XLA kernels instead of one kernel a step",
    )
    # the names older commands in the docs use (the same choices)
    hide = argparse.SUPPRESS
    g.add_argument(
        "--conv-impl", dest="conv", choices=("auto", "xla", "matmul", "pallas"), help=hide
    )
    enc = ("auto", "xla", "matmul")
    g.add_argument("--encoder-conv-impl", dest="encoder_conv", choices=enc, help=hide)
    g.add_argument("--lk-impl", dest="tracker", choices=("auto", "jax", "pallas"), help=hide)
    g.add_argument("--no-hoist-film", dest="film_in_loop", action="store_true", help=hide)
    g.add_argument("--fused-launch", dest="fused_launch", default="", help=hide)
    for gone in ("--upsample-impl", "--fast-norm"):
        g.add_argument(gone, dest="removed_" + gone[2:].replace("-", "_"), nargs="?", const="on",
                       help=hide)  # fmt: skip


def exec_config(args):
    """The ExecConfig of :func:`add_exec_args`' flags (a bad value fails here, before work)."""
    from dippest_jax.exec import ExecConfig, KernelConfig

    for gone in ("upsample_impl", "fast_norm"):
        if getattr(args, "removed_" + gone, None) is not None:
            raise SystemExit(
                f"--{gone.replace('_', '-')}: removed (never measured faster on a GPU; "
                "docs/architecture.md); run the command from the commit of its date"
            )
    spec = args.kernels
    if getattr(args, "fused_launch", ""):  # W:C[:S[:SPLIT[:PATHS[:MIN[:FUSE]]]]]
        f = args.fused_launch.split(":")
        if len(f) > 4 and f[4] != "1" or len(f) > 6 and f[6] != "0":
            raise SystemExit(
                "--fused-launch: several paths a program and one-kernel split blocks were "
                "removed (measured slower); use --kernels W:C[:S[:SPLIT[:MIN]]]"
            )
        spec = ":".join(f[:4] + f[5:6])
    kc = KernelConfig.parse(spec)
    if args.no_fused_tail:
        kc = dataclasses.replace(kc, fused_tail=False)
    return ExecConfig(
        conv=args.conv,
        encoder_conv=args.encoder_conv,
        tracker=args.tracker,
        dtype=args.dtype,
        unroll=args.unroll,
        band_unroll=args.band_unroll,
        wave_check=args.wave_check,
        wave_impl=args.wave_impl,
        band_impl=args.band_impl,
        hoist_film=not args.film_in_loop,
        kernels=kc,
    )


def run_info(checkpoint_source: str | None = None, **extra) -> dict:
    """What every run records: the date, the card, jax's version, the checkpoint (relative to
    the repository) and the environment's XLA flags."""
    import jax

    info = dict(
        date=datetime.date.today().isoformat(),
        device=jax.devices()[0].device_kind,
        jax=jax.__version__,
    )
    if checkpoint_source is not None:
        src = Path(checkpoint_source).resolve()
        info["checkpoint"] = str(src.relative_to(ROOT) if src.is_relative_to(ROOT) else src)
    if os.environ.get("XLA_FLAGS"):
        info["xla_flags"] = os.environ["XLA_FLAGS"]
    return {**info, **extra}
