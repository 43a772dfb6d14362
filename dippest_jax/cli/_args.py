"""Argument types and help texts the commands share."""

from __future__ import annotations

import argparse
from pathlib import Path

ASSETS = Path(__file__).resolve().parents[1] / "assets"
EXAMPLE_MAP = ASSETS / "example_map.png"
GUIDANCE_HELP = (
    "obstacle-cost guidance scale (dippest_jax.diffusion.guidance; 0 = off, the paper's "
    "sampler; 30 for the paper-design checkpoints, 2 for dipper_wave; "
    "experiments/sweep_guidance.py picks one for a network)"
)


FRAME_GUIDANCE_HELP = (
    "guidance of DiPPeST's candidates (dippest_jax.planning.dippest.frame_guidance): "
    "'recorded' (the checkpoint's own, as `dippest plan` uses it), 'none' (the paper's "
    "sampler; the default: with recorded guidance a first chunk of 1,024 legged robots did not "
    "finish in 230 s on a GPU, against 133 s unguided, docs/simulation.md) or a scale (the "
    "recorded settings at that scale)"
)


def frame_guidance_spec(text: str):
    """--guidance of the closed-loop commands: 'recorded', 'none' or a scale >= 0."""
    if text in ("recorded", "none"):
        return text
    try:
        return nonneg_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected 'recorded', 'none' or a finite number >= 0, got {text!r}"
        ) from None


def nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not v >= 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return v


def point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError as e:
        raise argparse.ArgumentTypeError(
            f"expected 'x,y' (x = column, y = row), got {text!r}"
        ) from e
    return x, y


LOCAL_CHECKPOINT_HELP = (
    "DiPPeR checkpoint for DiPPeST's local frames (default: checkpoints/dipper_wave_fast, with "
    "checkpoints/dipper_wave's frame-0 global plan; a given one plans both unless "
    "--global-checkpoint)"
)
GLOBAL_CHECKPOINT_HELP = (
    "another checkpoint for the frame-0 global plan (default: checkpoints/dipper_wave with the "
    "default local network, else --checkpoint's)"
)
