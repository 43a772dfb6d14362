"""Execution choices: how the same numbers are computed, never what they are.

One frozen :class:`ExecConfig` travels as a static field of the sampler's and DiPPeST's configs,
so it is part of every jit cache key: two calls that differ in an execution choice compile two
programs, and nothing is read from a module global at trace time. Every ``"auto"`` is resolved
once, at the outermost call, from the backend and the call's size (:meth:`ExecConfig.resolve`);
the functions below it receive concrete choices. The rules and the measurements behind them are
in ``docs/benchmarks.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import jax

CONV_CHOICES = ("xla", "matmul", "pallas")  # the U-Net's 1-D convolutions / the whole step
ENCODER_CONV_CHOICES = ("xla", "matmul")  # the image encoder's 2-D convolutions
TRACKER_CHOICES = ("jax", "pallas")  # Lucas-Kanade tracking
BAND_CHOICES = ("xla", "pallas")  # the guidance's band steps
WAVE_CHOICES = ("xla", "pallas")  # the learned-cost wavefront's sweeps
DTYPES = ("float32", "bfloat16", "float16")

# "auto" picks GEMM convolutions on GPU up to this many path points per U-Net call (batch x
# samples x horizon). Measured on H100s (docs/benchmarks.md): GEMM convolutions were faster at
# 64 points (paper-size network, batch 1: 46.5 vs 67.0 ms DDPM-100), ~512 (the DiPPeST frame of
# one environment, 4 candidates: 4.0 vs 9.0 ms DDIM-10) and level at 65,536 (batch 1024 x T 64:
# 140.4 vs 145.2 ms); cuDNN's were faster at 524,288 (1,024 environments x 4 candidates x 128
# points, the width-32 network: 116.4 vs 205.8 ms). The threshold sits between the last two.
AUTO_MATMUL_MAX_ROWS = 131_072
# The guidance's band steps (dippest_jax.diffusion.guidance.descend, 256 a denoising step with the
# shipped guidance) unrolled this many at a time on a GPU: on an H200 (2026-12-20,
# experiments/bench_descend.py) a denoising step's 256 band steps took 1.14 ms unrolled 16 against
# 5.92 ms one at a time for 4 paths (the one-environment frame), 5.49 against 7.05 ms for 4,096;
# unrolling 4 or 64 was within 10 % of 16. On the CPU they are within noise and unrolling only
# lengthens compiling, so there it stays 1.
AUTO_BAND_UNROLL = 16
# The wavefront of a model with propagated fields (LocalConfig.propagate sweeps) stops once its
# fields stop changing, checked every this many sweeps (unrolled between checks): the same
# fields bit for bit, in about a route's length of sweeps instead of all of them, with one loop
# trip per group instead of per sweep (networks.wavefront). 0: every sweep, one a scan step.
AUTO_WAVE_CHECK = 8
# The guidance's band steps on a GPU: "xla" (a loop of small kernels, unrolled band_unroll at a
# time) or "pallas" (a path's whole descent in one program of one kernel,
# dippest_jax.diffusion.band_pallas). On an H100 (2026-12-24, experiments/bench_descend.py) a
# denoising step's 256 band steps took 1.16 ms unrolled 16 against 3.94 ms in the kernel for 4
# paths, 5.35 against 84.6 ms for 4,096, so XLA's loop stays the default.
AUTO_BAND_IMPL = "xla"
# The wavefront's sweeps on a GPU: "xla" (a sweep a pass over the fields and costs in memory, the
# batch's slowest map setting the sweeps) or "pallas" (one program a map, its cells in registers,
# each map stopping at its own fixed point: dippest_jax.model.wave_pallas; the same fields).
# On an H200 (2026-12-25, experiments/profile_plan.py, batch 4,096 of 50x50 cells, 128 sweeps)
# the kernel took 3.5 us a map against XLA's 7.6, and a whole DDIM-2 plan 10.9 against 14.8.
AUTO_WAVE_IMPL = "pallas"
# ... and the fused Pallas step (where the call can take it) up to this many path points: at the
# DiPPeST frame of one environment (4 candidates of 64 points) 3.37 against 3.90 ms DDIM-10 and
# 21.6 against 28.9 ms DDPM-100 on an H100 (docs/benchmarks.md)
AUTO_PALLAS_MAX_ROWS = 512
# ... for networks no wider than this (the shipped (64, 128, 256) U-Net; the paper-size one was
# slower fused at batch 1: 47.9 / 6.01 against 45.4 / 5.53 ms DDPM-100 / DDIM-10, H100)
AUTO_PALLAS_MAX_WIDTH = 256


@dataclass(frozen=True)
class KernelConfig:
    """The fused Pallas step's launch and tiling (the same result for every value, up to float
    summation order; docs/benchmarks.md has the H100 measurements behind the defaults)."""

    num_warps: int = 4  # warps per program
    chunk_elems: int = 2048  # most elements of one input slice a program multiplies at once
    num_stages: int = 2  # > 1: the channel chunks as a loop Triton pipelines over this many stages
    split_k: int = 8  # > 1: big convolutions split over this many input-channel slices
    split_min_terms: int = 256  # ... when they sum at least this many terms (taps x channels)
    fused_tail: bool = True  # end each step with one kernel: final conv + update + inpainting

    def __post_init__(self):
        for name in ("num_warps", "chunk_elems", "num_stages", "split_k", "split_min_terms"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"kernels.{name}: expected an int >= 1, got {v!r}")
        if not isinstance(self.fused_tail, bool):
            raise ValueError(f"kernels.fused_tail: expected a bool, got {self.fused_tail!r}")

    @classmethod
    def parse(cls, spec: str | None) -> KernelConfig:
        """From "W:C[:S[:SPLIT[:MIN]]]" (num_warps, chunk_elems, num_stages, split_k,
        split_min_terms; fewer fields keep the defaults), as benchmark flags give it."""
        fields = spec.split(":") if spec else []
        names = ("num_warps", "chunk_elems", "num_stages", "split_k", "split_min_terms")
        if len(fields) > len(names) or not all(f.isdigit() for f in fields):
            raise ValueError(
                f"kernels: expected up to {len(names)} ints W:C[:S[:SPLIT[:MIN]]], got {spec!r}"
            )
        return cls(**{n: int(f) for n, f in zip(names, fields, strict=False)})


@dataclass(frozen=True)
class ExecConfig:
    """How sampling, encoding and tracking are computed.

    conv: the U-Net's 1-D convolutions, "xla" (XLA's convolution, cuDNN on GPU), "matmul"
    (stacked taps x one GEMM) or "pallas" (the whole denoising step in fused Pallas kernels,
    GPU); encoder_conv: the image encoder's 2-D
    convolutions, "xla" or "matmul"; tracker: Lucas-Kanade tracking in "jax" (vmapped XLA) or
    "pallas" (one kernel); "auto" resolves each from the backend and the call's size
    (:meth:`resolve`). dtype: the networks' compute dtype (None: the model config's). unroll:
    the denoising scan's unroll factor. band_unroll: the guidance's band steps' unroll factor.
    wave_check: the wavefront's early stop, every this many sweeps (0: none; the same fields
    either way). wave_impl: the wavefront's sweeps in "xla" or one "pallas" kernel a map (the
    same fields). band_impl: the band steps in "xla" or one "pallas" kernel a path. hoist_film:
    compute every step's FiLM vectors before the loop (they do not depend on x_t). kernels: the
    fused step's launch (:class:`KernelConfig`).
    bucket_group: DiPPeST's batched step with a horizon bucket per environment sorts the
    environments by bucket and samples them in groups of this many, each group only at the
    buckets its environments need (a vmap of the one-environment step, None, samples every
    bucket for every environment: ``lax.switch`` under ``vmap`` runs every branch).
    """

    conv: str = "auto"
    encoder_conv: str = "auto"
    tracker: str = "auto"
    dtype: str | None = None
    unroll: int = 1
    band_unroll: int | str = "auto"
    wave_check: int | str = "auto"
    wave_impl: str = "auto"
    band_impl: str = "auto"
    hoist_film: bool = True
    kernels: KernelConfig = field(default_factory=KernelConfig)
    bucket_group: int | None = 256

    def __post_init__(self):
        for name, choices in (
            ("conv", CONV_CHOICES),
            ("encoder_conv", ENCODER_CONV_CHOICES),
            ("tracker", TRACKER_CHOICES),
            ("band_impl", BAND_CHOICES),
            ("wave_impl", WAVE_CHOICES),
        ):
            v = getattr(self, name)
            if v != "auto" and v not in choices:
                raise ValueError(f"exec.{name}: expected 'auto' or one of {choices}, got {v!r}")
        if self.dtype is not None and self.dtype not in DTYPES:
            raise ValueError(f"exec.dtype: expected None or one of {DTYPES}, got {self.dtype!r}")
        if isinstance(self.unroll, bool) or not isinstance(self.unroll, int) or self.unroll < 1:
            raise ValueError(f"exec.unroll: expected an int >= 1, got {self.unroll!r}")
        b = self.band_unroll
        if b != "auto" and (isinstance(b, bool) or not isinstance(b, int) or b < 1):
            raise ValueError(f"exec.band_unroll: expected 'auto' or an int >= 1, got {b!r}")
        v = self.wave_check
        if v != "auto" and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            raise ValueError(f"exec.wave_check: expected 'auto' or an int >= 0, got {v!r}")
        if self.conv == "pallas" and not self.hoist_film:
            raise ValueError("exec.conv: 'pallas' needs hoist_film=True (it reads the FiLM table)")
        g = self.bucket_group
        if g is not None and (isinstance(g, bool) or not isinstance(g, int) or g < 1):
            raise ValueError(f"exec.bucket_group: expected None or an int >= 1, got {g!r}")
        if not isinstance(self.kernels, KernelConfig):
            raise ValueError(f"exec.kernels: expected a KernelConfig, got {self.kernels!r}")

    def replace(self, **changes) -> ExecConfig:
        return dataclasses.replace(self, **changes)

    @property
    def resolved(self) -> bool:
        return "auto" not in (
            self.conv, self.encoder_conv, self.tracker, self.band_unroll, self.wave_check,
            self.band_impl, self.wave_impl,
        )  # fmt: skip

    def resolve(
        self,
        rows: int | None = None,
        n_envs: int = 1,
        pallas_ok: bool = False,
        backend: str | None = None,
    ) -> ExecConfig:
        """Every "auto" made concrete for a call of ``rows`` path points per U-Net call (batch x
        samples x horizon; None: unknown, counted as small), ``n_envs`` images encoded at once,
        on ``backend`` (None: the default). ``pallas_ok``: the model and horizons can take the
        fused step. On a GPU: conv "pallas" up to AUTO_PALLAS_MAX_ROWS where allowed, else
        "matmul" up to AUTO_MATMUL_MAX_ROWS, else "xla"; encoder_conv "matmul" for one image,
        else "xla"; tracker "pallas"; band_unroll AUTO_BAND_UNROLL. Elsewhere "xla", "jax"
        (Pallas' interpreter is slow) and 1. wave_check AUTO_WAVE_CHECK everywhere; band_impl
        AUTO_BAND_IMPL and wave_impl AUTO_WAVE_IMPL on a GPU, else "xla". Concrete choices
        are kept."""
        gpu = (backend or jax.default_backend()) == "gpu"
        conv, enc, trk = self.conv, self.encoder_conv, self.tracker
        if conv == "auto":
            if not gpu:
                conv = "xla"
            elif pallas_ok and rows is not None and rows <= AUTO_PALLAS_MAX_ROWS:
                conv = "pallas"
            else:
                conv = "matmul" if rows is None or rows <= AUTO_MATMUL_MAX_ROWS else "xla"
        if enc == "auto":
            enc = "matmul" if gpu and n_envs == 1 else "xla"
        if trk == "auto":
            trk = "pallas" if gpu else "jax"
        band = self.band_unroll
        if band == "auto":
            band = AUTO_BAND_UNROLL if gpu else 1
        wave = AUTO_WAVE_CHECK if self.wave_check == "auto" else self.wave_check
        bimpl = self.band_impl
        if bimpl == "auto":
            bimpl = AUTO_BAND_IMPL if gpu else "xla"
        wimpl = self.wave_impl
        if wimpl == "auto":
            wimpl = AUTO_WAVE_IMPL if gpu else "xla"
        return self.replace(
            conv=conv, encoder_conv=enc, tracker=trk, band_unroll=band, wave_check=wave,
            band_impl=bimpl, wave_impl=wimpl,
        )  # fmt: skip


def check_exec(value, name: str = "exec") -> ExecConfig:
    if not isinstance(value, ExecConfig):
        raise TypeError(f"{name}: expected an ExecConfig, got {type(value).__name__}")
    return value
