"""Run DiPPeST over recorded camera footage and write the paper's Fig. 1-style overlay video
(global path red, local path green, local goal as a cross). Host-side I/O around the jitted
``init`` / ``step``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from dippest_jax.planning.dippest import DiPPeSTConfig, init, step

IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp")


def load_frames(source, max_frames: int | None = None) -> np.ndarray:
    """A video file or a folder of images -> [F, H, W, 3] uint8 RGB; every frame the same size."""
    src = Path(source)
    frames = []
    if src.is_dir():
        files = sorted(p for p in src.iterdir() if p.suffix.lower() in IMAGE_EXT)
        for p in files[:max_frames]:
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"frames: could not read {p}")
            frames.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    elif src.is_file():
        cap = cv2.VideoCapture(str(src))
        while max_frames is None or len(frames) < max_frames:
            ok, img = cap.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        cap.release()
    else:
        raise FileNotFoundError(f"frames: {src} does not exist")
    if len(frames) < 2:
        raise ValueError(f"frames: need at least 2 frames in {src}, found {len(frames)}")
    shapes = {f.shape for f in frames}
    if len(shapes) > 1:
        raise ValueError(f"frames: every frame must have the same size, found {sorted(shapes)}")
    return np.stack(frames)


def draw(frame, waypoints, kept, local_path, goal, scale: int):
    big = cv2.resize(frame, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    big = np.ascontiguousarray(big)
    px = lambda p: np.round((np.asarray(p) + 0.5) * scale).astype(np.int32)
    wp = np.asarray(waypoints)[np.asarray(kept)]
    if len(wp) > 1:
        cv2.polylines(big, [px(wp).reshape(-1, 1, 2)], False, (230, 40, 40), 2, cv2.LINE_AA)
    cv2.polylines(big, [px(local_path).reshape(-1, 1, 2)], False, (40, 200, 60), 2, cv2.LINE_AA)
    g = tuple(int(v) for v in px(goal))
    cv2.drawMarker(big, g, (230, 40, 40), cv2.MARKER_CROSS, 4 * scale, 2)
    return big


def run_on_frames(
    cfg: DiPPeSTConfig,
    params,
    frames,
    start_px,
    goal_px,
    key,
    out_path=None,
    fps: float = 10.0,
    progress=None,
    global_model=None,
):
    """DiPPeST over frames [F, H, W, 3] uint8; writes an MP4 to ``out_path`` if given.
    Returns a list of per-frame dicts (valid, horizon, n_replans, goal). ``global_model``
    (a ``(ModelConfig, params)`` pair, or with the network's ``NoiseSchedule`` third) plans
    the first frame's global path with another checkpoint than the local plans' (``cfg.model``,
    ``params``)."""
    g_cfg, g_params = cfg, params
    if global_model is not None:
        if not (isinstance(global_model, tuple) and len(global_model) in (2, 3)):
            raise ValueError(
                "global_model: expected a (ModelConfig, params) pair, a (ModelConfig, params, "
                "NoiseSchedule) triple or None"
            )
        sched = global_model[2] if len(global_model) == 3 else cfg.schedule
        g_cfg = dataclasses.replace(cfg, model=global_model[0], schedule=sched)
        g_params = global_model[1]
    init_j = jax.jit(lambda f, s, g, k: init(g_cfg, g_params, f, s, g, k))
    step_j = jax.jit(lambda st, f: step(cfg, params, st, f))
    state = init_j(
        jnp.asarray(frames[0]),
        jnp.asarray(start_px, jnp.float32),
        jnp.asarray(goal_px, jnp.float32),
        key,
    )
    scale = max(1, 480 // max(frames.shape[1:3]))
    h, w = frames.shape[1] * scale, frames.shape[2] * scale
    writer = None
    if out_path is not None:
        Path(out_path).parent.mkdir(parents=True, exist_ok=True)
        writer = cv2.VideoWriter(str(out_path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not writer.isOpened():
            raise OSError(f"out: could not open a video writer for {out_path}")
    log = []
    for i, f in enumerate(frames[1:], 1):
        state, plan = step_j(state, jnp.asarray(f))
        log.append(
            {
                "frame": i,
                "valid": bool(plan.valid),
                "horizon": int(plan.horizon),
                "n_replans": int(plan.n_replans),
                "goal": np.asarray(plan.goal).tolist(),
            }
        )
        if writer is not None:
            pic = draw(f, state.waypoints, state.kept, plan.path, plan.goal, scale)
            writer.write(cv2.cvtColor(pic, cv2.COLOR_RGB2BGR))
        if progress is not None:
            progress(i, len(frames) - 1)
    if writer is not None:
        writer.release()
    return log
