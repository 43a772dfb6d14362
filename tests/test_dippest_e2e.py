"""End to end on a synthetic camera sequence, with the shipped checkpoints: the global plan passes
close to an obstacle, and the local plans go around it."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax.planning.dippest import DiPPeSTConfig, init, step
from dippest_jax.planning.planner import DEFAULT_CHECKPOINT, load_planner
from dippest_jax.planning.validity import densify

S = 100
FAST_CHECKPOINT = DEFAULT_CHECKPOINT.parent / "dipper_fast"  # one U-Net level (its README)
WAVE_FAST_CHECKPOINT = DEFAULT_CHECKPOINT.parent / "dipper_wave_fast"  # map-reading, one level
BOX = (slice(95, 125), slice(30, 58))  # rows, cols of the obstacle before the camera shift


def frame(shift: float):
    """A light textured floor with a dark box ahead of the robot (bottom-centre of the frame);
    the robot walks ``shift`` px forwards, so the scene moves down the frame. -> (rgb, box mask)"""
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur((rng.random((S + 40, S)) * 40 + 205).astype(np.float32), (0, 0), 1.5)
    box = np.zeros((S + 40, S), np.float32)
    box[BOX] = 1.0
    img = np.where(box > 0, 25.0, tex)
    m = np.float32([[1, 0, 0], [0, 1, shift - 40]])
    warp = lambda a, f: cv2.warpAffine(a, m, (S, S), flags=f, borderMode=cv2.BORDER_REFLECT101)
    rgb = np.clip(warp(img, cv2.INTER_LINEAR), 0, 255).astype(np.uint8)
    return np.repeat(rgb[..., None], 3, -1), warp(box, cv2.INTER_NEAREST) > 0.5


def hits(path, box) -> bool:
    d = np.clip(np.round(np.asarray(densify(jnp.asarray(path)))).astype(int), 0, S - 1)
    return bool(box[d[:, 1], d[:, 0]].any())


def _init(cfg, params, f0):
    """``init`` jitted (called eagerly it runs op by op: ~4x slower here)."""
    go = jax.jit(
        lambda f: init(cfg, params, f, cfg.current, jnp.array([49.5, 3.0]), jax.random.key(0))
    )
    return go(jnp.asarray(f0))


# the shipped default network in the guided test below and, without guidance, with --slow
@pytest.mark.parametrize(
    "checkpoint",
    [
        pytest.param(DEFAULT_CHECKPOINT, marks=pytest.mark.slow),
        FAST_CHECKPOINT,
        pytest.param(WAVE_FAST_CHECKPOINT, marks=pytest.mark.slow),
    ],
    ids=lambda p: p.name,
)
def test_local_plans_avoid_the_obstacle_the_global_plan_passes_close_to(checkpoint):
    if not checkpoint.is_dir():
        pytest.skip(f"no shipped checkpoint {checkpoint.name}")
    planner = load_planner(checkpoint)
    cfg = DiPPeSTConfig(model=planner.cfg, replans=15)
    f0, box0 = frame(0.0)
    st = _init(cfg, planner.params, f0)
    # the global plan: straight up the frame 4 px right of the box's right edge (column 57)
    n = cfg.n_waypoints
    gp = np.stack([np.full(n, 62.0), np.linspace(95.0, 3.0, n)], -1).astype(np.float32)
    cols = np.nonzero(box0.any(0))[0]
    assert 0 < gp[0, 0] - cols.max() <= 5  # it passes close to the obstacle
    st = st.replace(waypoints=jnp.asarray(gp), last_path=st.last_path * 0 + cfg.current)
    step_j = jax.jit(lambda s, f: step(cfg, planner.params, s, f))
    n_valid, needed_detour = 0, 0
    for i in range(1, 8):
        f, box = frame(1.0 * i)
        st, plan = step_j(st, jnp.asarray(f))
        straight = np.linspace(np.asarray(cfg.current), np.asarray(plan.goal), 64)
        needed_detour += hits(straight, box)  # the straight line to the local goal is blocked
        assert not box[int(round(float(plan.goal[1]))), int(round(float(plan.goal[0])))]
        # valid plans go around the box; a kept (fallback) plan, moved with the image, too
        assert not hits(plan.path, box), f"frame {i}: the local path crosses the obstacle"
        n_valid += bool(plan.valid)
    assert needed_detour >= 5
    assert n_valid >= 2


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.is_dir(), reason="no shipped checkpoint")
def test_guided_local_plans_are_valid_at_the_first_candidate():
    """With obstacle-cost guidance on the validity mask (DiPPeSTConfig.guidance), the same scene
    needs almost no replanning (a one-off run of this scene with 4 candidates, 7 frames, found
    candidate 0 valid in 7 frames guided and a valid candidate in 1 frame unguided)."""
    from dippest_jax.diffusion.guidance import GuidanceConfig

    planner = load_planner()
    cfg = DiPPeSTConfig(model=planner.cfg, replans=1, guidance=GuidanceConfig(scale=30.0))
    f0, _ = frame(0.0)
    st = _init(cfg, planner.params, f0)
    n = cfg.n_waypoints
    gp = np.stack([np.full(n, 62.0), np.linspace(95.0, 3.0, n)], -1).astype(np.float32)
    st = st.replace(waypoints=jnp.asarray(gp), last_path=st.last_path * 0 + cfg.current)
    step_j = jax.jit(lambda s, f: step(cfg, planner.params, s, f))
    first = 0
    for i in range(1, 6):
        f, box = frame(1.0 * i)
        st, plan = step_j(st, jnp.asarray(f))
        assert not hits(plan.path, box), f"frame {i}: the local path crosses the obstacle"
        first += int(plan.n_replans) == 0
    assert first >= 4
