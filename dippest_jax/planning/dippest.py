"""DiPPeST: the zero-shot local planner (Sec. IV), one environment at a time.

``init`` plans a global path with DiPPeR on the first frame and keeps ``n_waypoints`` points of
it; each ``step`` tracks the waypoints and the goal into the new frame (pyramidal LK, eq. 2),
selects an intermediate waypoint (eqs. 3-4), builds the ROI and picks the local goal px*
(eqs. 5-6), sets the path step count ps (eq. 7), generates the local path with DiPPeR and
checks it (every path pixel inside the ROI and within tau of px_int).

Static buckets: ps is mapped to the smallest of ``horizon_buckets`` >= ps (in network pixels).
One environment runs only its own bucket (``lax.switch``); under ``jax.vmap`` the switch
becomes a select, so every bucket is computed for every environment and each environment keeps
its own: results equal single-environment planning exactly, at the cost of the sum of the
buckets' sampling (the frame is encoded once, outside the switch). ``batch_horizon="max"``
trades that equality for speed: the batched step samples every environment at the batch's
largest bucket (one bucket computed, chosen at run time by a scalar ``lax.switch``), which
equals single-environment planning with that bucket as the only one. Paths are returned padded
to the largest bucket by repeating their last point.

Replanning: the R + 1 candidates (``replans``) are drawn in parallel with independent noise and
the first valid one is kept, which is the sequential "replan with fresh noise up to R times"
with the draws made up front; ``n_replans`` is its index. When none is valid the fallback is
``"keep"`` (return the previous valid path, ``valid=False``, moved by the median LK displacement
of the tracked waypoints so that it stays on the same ground as the camera moves) or ``"stop"``
(a path that stays at the current position).

Guidance (``guidance``, an extension, off by default): every candidate is drawn with
obstacle-cost guidance (:mod:`dippest_jax.diffusion.guidance`) whose free space is exactly what the
validity check accepts (the ROI's pixels within tau of px_int; for the global plan, the frame's
pixels within tau of the start's intensity), so fewer candidates are rejected;
``tests/test_dippest_e2e.py`` measures it.

Two checkpoints: the state holds no network, so ``init`` and ``step`` may take different
checkpoints (each its own ``cfg.model`` and ``params``, every other field of the config the
same), e.g. a deep network for the 128-point global plan and a shallow, faster one for the
per-frame local plans. The network enters only sampling: tracking, selection, the local goal and
ps are the same with either (``tests/test_dippest.py``).

Recovery for what the world does: waypoints lost by the tracker are dropped; when all are lost
the tracked goal is the waypoint; a lost goal keeps its last position.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import partial

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from dippest_jax._checks import check_array
from dippest_jax.diffusion.guidance import GuidanceConfig, check_guidance_config, obstacle_cost
from dippest_jax.diffusion.sampler import (
    SamplerConfig,
    pallas_ok,
    sample_from_cond,
    with_exec_dtype,
)
from dippest_jax.diffusion.schedulers import NoiseSchedule
from dippest_jax.exec import ExecConfig
from dippest_jax.model import (
    ModelConfig,
    encode_problem,
    net_to_pixels,
    pixels_to_net,
)
from dippest_jax.planning.lk import LKConfig, Pyramid, build_pyramid, to_gray, track
from dippest_jax.planning.planner import prepare_images
from dippest_jax.planning.selection import (
    LUMA,
    SelectionConfig,
    horizon_bucket,
    path_steps,
    roi_mask,
    roi_stats,
    select_waypoint,
)
from dippest_jax.planning.validity import free_points


@dataclass(frozen=True)
class DiPPeSTConfig:
    model: ModelConfig
    lk: LKConfig = field(default_factory=LKConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    n_waypoints: int = 16
    horizon_buckets: tuple[int, ...] = (32, 64, 128)
    global_horizon: int = 128
    scheduler: str = "ddim"  # or "ddpm", "dpm++2m" or a dippest_jax.diffusion.solvers.Solver
    steps: int = 10
    replans: int = 3  # R: candidates = R + 1
    fallback: str = "keep"  # or "stop"
    # where a local candidate's pixels must lie within tau of px_int: "roi" (inside the ROI
    # box as well: a candidate that leaves the box is rejected) or "frame" (anywhere in the
    # frame: the ROI sets px_int and the local goal, and a detour may leave it). Sec. IV-C
    # evaluates the trajectory "within the ROI"; which of the two it means is not said
    check_region: str = "roi"
    current_px: tuple[float, float] | None = None  # default: bottom-centre of the frame
    frame_hw: tuple[int, int] = (100, 100)
    batch_horizon: str = "own"  # batched step: "own" bucket per env, or the batch's "max"
    # how sampling, encoding and tracking are computed (dippest_jax.exec; the same result up to
    # float rounding). make_batched resolves "auto" for the whole batch; a caller vmapping
    # ``step`` itself over many environments should resolve it with :func:`for_batch` (inside
    # its vmap the sampler sees one environment and would pick as for one)
    exec: ExecConfig = field(default_factory=ExecConfig)
    # obstacle-cost guidance of every candidate (dippest_jax.diffusion.guidance; scale 0 = off, the
    # paper): the cost map is the complement of what the validity check accepts, the ROI's pixels
    # within tau of px_int (the whole frame within tau of the start's intensity for the global plan)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    # warm-started replanning (SDEdit-style): each frame's candidates start from the previous
    # frame's plan moved with the image (the median LK flow of the kept waypoints), resampled to
    # the bucket and bent onto this frame's start and local goal, noised to the timestep this
    # many steps before the end; only those steps run. None (or >= steps): every frame denoises
    # from pure noise, as the paper does
    warm_steps: int | None = None
    # the noise schedule the network was trained with (Planner.schedule; the paper's by default)
    schedule: NoiseSchedule = field(default_factory=NoiseSchedule)

    def __post_init__(self):
        check_guidance_config(self.guidance)
        if self.guidance.route_noise > 0:
            raise ValueError(
                "guidance.route_noise: the local planner's candidates share one frame's fields "
                "(per-sample routes are for global plans); set it to 0"
            )
        if self.guidance.route_start > 0:
            raise ValueError(
                "guidance.route_start: the local planner starts its candidates from noise or "
                "from the previous plan (warm_steps), not from the route; set it to 0"
            )
        if not isinstance(self.schedule, NoiseSchedule):
            raise TypeError(f"schedule: expected a NoiseSchedule, got {self.schedule!r}")
        if self.fallback not in ("keep", "stop"):
            raise ValueError(f"fallback: expected 'keep' or 'stop', got {self.fallback!r}")
        if self.check_region not in ("roi", "frame"):
            raise ValueError(f"check_region: expected 'roi' or 'frame', got {self.check_region!r}")
        if self.batch_horizon not in ("own", "max"):
            raise ValueError(f"batch_horizon: expected 'own' or 'max', got {self.batch_horizon!r}")
        if not isinstance(self.exec, ExecConfig):
            raise TypeError(f"exec: expected an ExecConfig, got {self.exec!r}")
        if not self.horizon_buckets or any(b % 8 for b in self.horizon_buckets):
            raise ValueError(
                f"horizon_buckets: expected multiples of 8, got {self.horizon_buckets}"
            )

    @property
    def t_max(self) -> int:
        return max(max(self.horizon_buckets), self.global_horizon)

    @property
    def current(self) -> jax.Array:
        h, w = self.frame_hw
        c = self.current_px if self.current_px is not None else ((w - 1) / 2.0, h - 1.0)
        return jnp.asarray(c, jnp.float32)


@flax.struct.dataclass
class LocalPlan:
    path: jax.Array  # [t_max, 2] frame pixels
    goal: jax.Array  # [2] px*
    ps: jax.Array  # eq. (7), float
    px_var: jax.Array  # eq. (5): the ROI's pixel variance, float in [0, 0.5]
    horizon: jax.Array  # the bucket used, int
    valid: jax.Array  # bool
    n_replans: jax.Array  # int: index of the kept candidate (R + 1 when none was valid)
    waypoint: jax.Array  # [2] the intermediate waypoint


@flax.struct.dataclass
class DiPPeSTState:
    waypoints: jax.Array  # [N, 2]
    kept: jax.Array  # [N] bool
    goal: jax.Array  # [2] tracked global goal
    prev_pyr: Pyramid
    prev_int: jax.Array  # float, -1 = none yet
    last_path: jax.Array  # [t_max, 2]
    global_path: jax.Array  # [t_max, 2]
    key: jax.Array


def _pad(path, t_max):
    return jnp.concatenate([path, jnp.repeat(path[-1:], t_max - path.shape[0], axis=0)])


def _allowed(grey, mask, px_int, tau):
    """[H, W] bool: the pixels a path may cross, inside ``mask`` and within tau of px_int."""
    return mask & (jnp.abs(grey - px_int) <= tau)


def _path_ok(allowed, path):
    """Every dense path point finite, inside the frame and on an allowed pixel."""
    return jnp.all(free_points(allowed, path))


def _resample(path, t: int):
    """path [N, 2] -> [t, 2] evenly spaced along its arc length (repeated points are fine)."""
    seg = jnp.linalg.norm(jnp.diff(path, axis=0), axis=-1)
    d = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg)])
    s = jnp.linspace(0.0, 1.0, t) * d[-1]
    return jnp.stack([jnp.interp(s, d, path[:, k]) for k in range(2)], axis=-1)


def _warm_path(prev_px, start_px, goal_px, t: int):
    """The previous plan (frame pixels, already moved with the image) resampled to t points and
    bent so it runs from start to goal: each point shifted by the endpoints' offsets, blended
    along the path."""
    p = _resample(prev_px, t)
    w = jnp.linspace(0.0, 1.0, t)[:, None]
    return p + (1.0 - w) * (start_px - p[0]) + w * (goal_px - p[-1])


def _candidates(cfg: DiPPeSTConfig, params, enc, start_px, goal_px, key, horizon: int, allowed,
                prev_px=None):  # fmt: skip
    """R + 1 DiPPeR samples [R + 1, horizon, 2] in frame pixels from start to goal; enc is the
    frame's encoding for this start and goal (:func:`_encode`: encoded once per frame, shared
    by every bucket); allowed [H, W] bool: the pixels the validity check accepts (guidance's
    free space; unused when off); prev_px [N, 2]: the warm start's previous plan (used when
    ``cfg.warm_steps`` is set)."""
    scfg = SamplerConfig(
        cfg.scheduler,
        cfg.steps,
        horizon,
        cfg.replans + 1,
        inpaint=True,
        schedule=cfg.schedule,
        guidance=cfg.guidance,
        exec=cfg.exec,
        warm_steps=cfg.warm_steps,
    )
    s = pixels_to_net(cfg.model, start_px[None], cfg.frame_hw)
    g = pixels_to_net(cfg.model, goal_px[None], cfg.frame_hw)
    cond, local_map = enc
    local_maps = None if local_map is None else local_map[None]
    costs = None
    if cfg.guidance.on:
        ref = max(cfg.model.layout.image_size)
        costs = obstacle_cost(allowed, cfg.guidance.sigmas, ref)[None]
    init = None
    if scfg.first_step and prev_px is not None:
        warm = pixels_to_net(
            cfg.model, _warm_path(prev_px, start_px, goal_px, horizon), cfg.frame_hw
        )
        init = jnp.broadcast_to(warm, (1, cfg.replans + 1, horizon, 2))
    out = sample_from_cond(
        cfg.model, scfg, params, cond[None], s, g, key[None], costs, local_maps, init
    )[0]
    return net_to_pixels(cfg.model, out, cfg.frame_hw)


def _encode(cfg: DiPPeSTConfig, params, frame, start_px, goal_px):
    """The frame's conditioning for a plan from start_px to goal_px (frame pixels) -> (cond
    [D], local map [h, w, C] or None): the image is encoded once; a model with local map
    features (``cfg.model.local``) also reads the endpoints in its encoder."""
    img = prepare_images(cfg.model, frame[None])
    ex = cfg.exec.resolve(n_envs=1)  # concrete choices are kept
    s = pixels_to_net(cfg.model, start_px[None], cfg.frame_hw)
    g = pixels_to_net(cfg.model, goal_px[None], cfg.frame_hw)
    model = with_exec_dtype(cfg.model, ex)
    cond, local_map = encode_problem(
        model, params, img, s, g, ex.encoder_conv, wave_check=ex.wave_check,
        wave_impl=ex.wave_impl,
    )  # fmt: skip
    return cond[0], None if local_map is None else local_map[0]


def _first_valid(cands, ok):
    idx = jnp.argmax(ok)  # first True (0 when none)
    return cands[idx], jnp.any(ok), jnp.where(jnp.any(ok), idx, ok.shape[0])


def _check_frame(cfg: DiPPeSTConfig, frame):
    check_array("frame", frame, 3, (*cfg.frame_hw, 3), kind="uint8")


def init(cfg: DiPPeSTConfig, params, first_frame, start_px, goal_px, key) -> DiPPeSTState:
    """first_frame [H, W, 3] uint8 (H, W = cfg.frame_hw); start_px, goal_px [2] frame pixels."""
    _check_frame(cfg, first_frame)
    h, w = cfg.frame_hw
    for name, p in (("start_px", start_px), ("goal_px", goal_px)):
        check_array(name, p, 1, (2,), kind="float")
        if not isinstance(p, jax.core.Tracer):
            a = np.asarray(p)
            if a[0] < 0 or a[0] > w - 1 or a[1] < 0 or a[1] > h - 1:
                raise ValueError(f"{name}: must lie inside the {w}x{h} frame, got {a.tolist()}")
    key, k_plan = jax.random.split(key)
    enc = _encode(cfg, params, first_frame, start_px, goal_px)
    grey = jnp.round(first_frame.astype(jnp.float32) @ LUMA)
    # the global plan keeps to the start pixel's intensity (tau), over the whole frame
    start_int = grey[jnp.round(start_px[1]).astype(int), jnp.round(start_px[0]).astype(int)]
    allowed = _allowed(grey, jnp.ones(cfg.frame_hw, bool), start_int, cfg.selection.tau)
    cands = _candidates(cfg, params, enc, start_px, goal_px, k_plan, cfg.global_horizon, allowed)
    ok = jax.vmap(_path_ok, (None, 0))(allowed, cands)
    path, _, _ = _first_valid(cands, ok)
    idx = jnp.linspace(0, path.shape[0] - 1, cfg.n_waypoints).round().astype(jnp.int32)
    return DiPPeSTState(
        waypoints=path[idx],
        kept=jnp.ones(cfg.n_waypoints, bool),
        goal=goal_px.astype(jnp.float32),
        prev_pyr=build_pyramid(cfg.lk, to_gray(first_frame)),
        prev_int=start_int,
        last_path=_pad(path, cfg.t_max),
        global_path=_pad(path, cfg.t_max),
        key=key,
    )


@flax.struct.dataclass
class _Frame:
    """Per-frame quantities ``step`` computes before sampling (internal)."""

    key: jax.Array
    k_plan: jax.Array
    pyr: Pyramid
    q: jax.Array
    ok_pts: jax.Array
    kept: jax.Array
    goal: jax.Array
    target: jax.Array
    mask: jax.Array
    local_goal: jax.Array
    px_int: jax.Array
    px_var: jax.Array
    ps: jax.Array
    horizon: jax.Array
    enc: tuple  # (cond [D], local map [h, w, C] or None), see _encode
    grey: jax.Array
    prev_path: jax.Array  # [t_max, 2] the previous plan moved with the image


def _prepare(cfg: DiPPeSTConfig, params, state: DiPPeSTState, frame, tracked=None) -> _Frame:
    sel = cfg.selection
    key, k_plan = jax.random.split(state.key)
    if tracked is None:
        pyr = build_pyramid(cfg.lk, to_gray(frame))
        pts = jnp.concatenate([state.waypoints, state.goal[None]])
        q, ok_pts, _ = track(cfg.lk, state.prev_pyr, pyr, pts, cfg.exec.tracker)  # eq. (2)
    else:  # the caller's tracks (e.g. from odometry); the pyramid is LK's only
        pyr = state.prev_pyr
        q, ok_pts = _check_tracked(cfg, tracked)
    kept = state.kept & ok_pts[:-1]
    goal = jnp.where(ok_pts[-1], q[-1], state.goal)
    cur = cfg.current
    wp = select_waypoint(sel, cur, q[:-1], kept, goal)
    target = jnp.where(wp.ok, wp.point, goal)
    mask = roi_mask(sel, cfg.frame_hw, cur, target)
    st = roi_stats(sel, frame, mask, target, state.prev_int)
    # px_d in network pixels, so ps and the buckets are in the units DiPPeR was trained in
    nh, nw = cfg.model.layout.image_size
    scale = jnp.array([(nw - 1) / (cfg.frame_hw[1] - 1), (nh - 1) / (cfg.frame_hw[0] - 1)])
    px_d = jnp.linalg.norm((st.goal - cur) * scale)
    ps = path_steps(sel, px_d, st.px_var)  # eq. (7)
    return _Frame(
        key=key,
        k_plan=k_plan,
        pyr=pyr,
        q=q,
        ok_pts=ok_pts,
        kept=kept,
        goal=goal,
        target=target,
        mask=mask,
        local_goal=st.goal,
        px_int=st.px_int,
        px_var=st.px_var,
        ps=ps,
        horizon=horizon_bucket(ps, cfg.horizon_buckets),
        enc=_encode(cfg, params, frame, cur, st.goal),
        grey=jnp.round(frame.astype(jnp.float32) @ LUMA),
        prev_path=_moved(state, q, ok_pts),
    )


def _moved(state: DiPPeSTState, q, ok_pts):
    """The previous path moved with the image: the median LK displacement of the waypoints kept
    in both frames (zero when none is), so a kept path stays on the ground it was planned on."""
    moved = state.kept & ok_pts[:-1]
    disp = jnp.where(moved[:, None], q[:-1] - state.waypoints, jnp.nan)
    flow = jnp.where(jnp.any(moved), jnp.nanmedian(disp, axis=0), 0.0)
    return state.last_path + flow


def _sample_local(cfg: DiPPeSTConfig, params, f: _Frame, t: int):
    """R + 1 candidates at horizon t, the first valid one -> (path [t_max, 2], valid, n)."""
    region = f.mask if cfg.check_region == "roi" else jnp.ones_like(f.mask)
    allowed = _allowed(f.grey, region, f.px_int, cfg.selection.tau)
    c = _candidates(
        cfg, params, f.enc, cfg.current, f.local_goal, f.k_plan, t, allowed, f.prev_path
    )
    ok = jax.vmap(_path_ok, (None, 0))(allowed, c)
    path, valid, n = _first_valid(c, ok)
    return _pad(path, cfg.t_max), valid, n


def _finish(cfg: DiPPeSTConfig, state: DiPPeSTState, f: _Frame, path, valid, n_rep, horizon):
    last_path = f.prev_path  # the previous path, moved with the image (_moved)
    if cfg.fallback == "keep":
        fallback = last_path
    else:
        fallback = jnp.broadcast_to(cfg.current, path.shape)
    path = jnp.where(valid, path, fallback)
    new = state.replace(
        waypoints=f.q[:-1],
        kept=f.kept,
        goal=f.goal,
        prev_pyr=f.pyr,
        prev_int=jnp.where(valid, f.px_int, state.prev_int),
        last_path=jnp.where(valid, path, last_path),
        key=f.key,
    )
    plan = LocalPlan(
        path=path,
        goal=f.local_goal,
        ps=f.ps,
        px_var=f.px_var,
        horizon=horizon,
        valid=valid,
        n_replans=n_rep,
        waypoint=f.target,
    )
    return new, plan


def _by_bucket(cfg: DiPPeSTConfig, horizon, sample):
    """``sample(t)`` for the static bucket t equal to ``horizon`` (one ``lax.switch``)."""
    buckets = sorted(cfg.horizon_buckets)
    b_idx = jnp.searchsorted(jnp.asarray(buckets), horizon)
    return jax.lax.switch(b_idx, [lambda _, t=t: sample(t) for t in buckets], None)


def _check_tracked(cfg: DiPPeSTConfig, tracked):
    if not isinstance(tracked, tuple | list) or len(tracked) != 2:
        raise ValueError(
            "tracked: expected (points [n_waypoints + 1, 2], ok [n_waypoints + 1]), got "
            f"{type(tracked).__name__}"
        )
    q, ok = tracked
    n = cfg.n_waypoints + 1
    check_array("tracked points", q, 2, (n, 2), kind="float")
    check_array("tracked ok", ok, 1, (n,))
    if ok.dtype != jnp.bool_:
        raise ValueError(f"tracked ok: expected a bool array, got {ok.dtype}")
    return q.astype(jnp.float32), ok


def step(cfg: DiPPeSTConfig, params, state: DiPPeSTState, frame, tracked=None):
    """frame [H, W, 3] uint8 -> (new state, LocalPlan).

    ``tracked``: None (the waypoints and the goal tracked into ``frame`` by pyramidal LK, eq.
    2, as the paper) or the caller's tracks (points [n_waypoints + 1, 2] in ``frame``'s pixels,
    the waypoints then the goal, and ok [n_waypoints + 1] bool), e.g. from the robot's odometry
    (:mod:`dippest_jax.sim.planned`'s ``tracker="odometry"``; an extension)."""
    _check_frame(cfg, frame)
    f = _prepare(cfg, params, state, frame, tracked)
    path, valid, n_rep = _by_bucket(cfg, f.horizon, lambda t: _sample_local(cfg, params, f, t))
    return _finish(cfg, state, f, path, valid, n_rep, f.horizon)


def _prepare_batch(cfg: DiPPeSTConfig, params, states, frames, tracked):
    """``_prepare`` vmapped over environments (``tracked``: None, or stacked tracks)."""
    tracked = None if tracked is None else tuple(tracked)
    return jax.vmap(partial(_prepare, cfg), in_axes=(None, 0, 0, 0))(
        params, states, frames, tracked
    )


def _step_batch_max(cfg: DiPPeSTConfig, params, states: DiPPeSTState, frames, tracked=None):
    """The batched step of ``batch_horizon="max"``: every environment samples at the batch's
    largest bucket, so exactly one bucket is computed (a scalar ``lax.switch``)."""
    f = _prepare_batch(cfg, params, states, frames, tracked)
    h = jnp.max(f.horizon)
    sample_b = lambda t: jax.vmap(lambda fe: _sample_local(cfg, params, fe, t))(f)
    path, valid, n_rep = _by_bucket(cfg, h, sample_b)
    hb = jnp.broadcast_to(h, f.horizon.shape)
    return jax.vmap(partial(_finish, cfg))(states, f, path, valid, n_rep, hb)


def _step_batch_grouped(
    cfg: DiPPeSTConfig, params, states: DiPPeSTState, frames, group: int, tracked=None
):
    """The batched step of ``batch_horizon="own"`` (each environment at its own bucket, as it
    would plan alone) computing each environment's bucket only: the environments sorted by
    bucket, in groups of ``group``; each group samples a bucket only when one of its
    environments needs it (``lax.cond``), so a batch costs about the sum of its own horizons
    instead of every bucket for every environment."""
    f = _prepare_batch(cfg, params, states, frames, tracked)
    n = frames.shape[0]
    g = min(group, n)
    m = -(-n // g) * g
    order = jnp.argsort(f.horizon, stable=True)
    idx = jnp.concatenate([order, jnp.broadcast_to(order[-1:], (m - n,))])  # pad: the last env
    fg = jax.tree.map(lambda a: a[idx].reshape(m // g, g, *a.shape[1:]), f)
    t_max = cfg.t_max

    def one_group(fe):
        out = (
            jnp.zeros((g, t_max, 2), jnp.float32),
            jnp.zeros(g, bool),
            jnp.zeros(g, jnp.int32),
        )
        for t in sorted(cfg.horizon_buckets):
            need = fe.horizon == t

            def run(o, t=t, need=need):
                p, v, r = jax.vmap(lambda x: _sample_local(cfg, params, x, t))(fe)
                return (
                    jnp.where(need[:, None, None], p, o[0]),
                    jnp.where(need, v, o[1]),
                    jnp.where(need, r.astype(jnp.int32), o[2]),
                )

            out = jax.lax.cond(jnp.any(need), run, lambda o: o, out)
        return out

    path, valid, n_rep = jax.lax.map(one_group, fg)
    back = jnp.argsort(order)  # sorted position of each environment
    path, valid, n_rep = (a.reshape(m, *a.shape[2:])[back] for a in (path, valid, n_rep))
    return jax.vmap(partial(_finish, cfg))(states, f, path, valid, n_rep, f.horizon)


def step_batch(cfg: DiPPeSTConfig, params, states: DiPPeSTState, frames, tracked=None):
    """``step`` for a batch of environments (states and frames [E, H, W, 3] stacked), by
    ``cfg.batch_horizon``: "own", each environment at its own bucket, exactly as alone (sorted
    groups of ``cfg.exec.bucket_group``; None: a vmap of ``step``, every bucket computed), or
    "max", the batch's largest bucket for all (one bucket computed). Resolve ``cfg.exec`` for
    the batch first (:func:`for_batch`). ``tracked``: None (LK) or ``step``'s, stacked."""
    if cfg.batch_horizon == "max":
        return _step_batch_max(cfg, params, states, frames, tracked)
    if cfg.exec.bucket_group is None or len(cfg.horizon_buckets) == 1:
        tracked = None if tracked is None else tuple(tracked)
        return jax.vmap(partial(step, cfg), in_axes=(None, 0, 0, 0))(
            params, states, frames, tracked
        )
    return _step_batch_grouped(cfg, params, states, frames, cfg.exec.bucket_group, tracked)


def make_batched(cfg: DiPPeSTConfig):
    """(init_fn, step_fn), jitted and vmapped over environments: init_fn(params, frames [E, H, W,
    3], starts [E, 2], goals [E, 2], keys [E]); step_fn(params, states, frames [E, H, W, 3]).

    ``cfg.batch_horizon``: "own" (each environment its own bucket; equals single-environment
    ``step``; only the buckets in use are computed, see :func:`step_batch`) or "max" (the
    batch's largest bucket for all; one bucket is computed; equals single-environment ``step``
    with that one bucket).

    ``cfg.exec``'s "auto" choices are resolved for the batch size when the functions are traced
    (:func:`for_batch`): the sampler inside the vmap sees one environment only."""

    def init_all(params, frames, starts, goals, keys):
        c = for_batch(cfg, frames.shape[0], cfg.global_horizon)
        return jax.vmap(partial(init, c), in_axes=(None, 0, 0, 0, 0))(
            params, frames, starts, goals, keys
        )

    def step_all(params, states, frames):
        check_array("frames", frames, 4, (None, *cfg.frame_hw, 3), kind="uint8")
        c = for_batch(cfg, frames.shape[0], cfg.horizon_buckets)
        return step_batch(c, params, states, frames)

    return jax.jit(init_all), jax.jit(step_all)


def batch_exec(cfg: DiPPeSTConfig, n_envs: int, horizons, backend: str | None = None) -> ExecConfig:
    """``cfg.exec`` resolved for ``n_envs`` environments sampling R + 1 candidates at each of
    ``horizons`` (an int or a tuple of them; rows counted at the largest), "pallas" only where
    every horizon can take the fused step; ``backend`` None: the default one."""
    hs = (horizons,) if isinstance(horizons, int) else tuple(horizons)
    rows = n_envs * (cfg.replans + 1) * max(hs)
    ok = pallas_ok(cfg.model, hs, cfg.exec.hoist_film)
    return cfg.exec.resolve(rows=rows, n_envs=n_envs, pallas_ok=ok, backend=backend)


def for_batch(cfg: DiPPeSTConfig, n_envs: int, horizons) -> DiPPeSTConfig:
    """``cfg`` with ``exec``'s "auto" resolved for ``n_envs`` environments sampling at
    ``horizons`` (:func:`batch_exec`): for callers that vmap ``init`` / ``step`` themselves
    (inside a vmap the sampler sees one environment)."""
    return dataclasses.replace(cfg, exec=batch_exec(cfg, n_envs, horizons))


def frame_guidance(recorded: GuidanceConfig, spec="recorded") -> GuidanceConfig:
    """The guidance of DiPPeST's frames from a checkpoint's recorded guidance
    (``Planner.guidance``) and ``spec``: ``"recorded"`` (the checkpoint's own, less its route
    noise and route start: a frame's candidates share its fields and start from noise or the
    previous plan), ``"none"`` or 0 (off: the paper's sampler), a scale > 0 (the recorded
    settings at that scale), or a :class:`GuidanceConfig` (as given)."""
    if isinstance(spec, GuidanceConfig):
        return spec
    if spec == "none":
        return GuidanceConfig()
    if spec == "recorded":
        g = recorded
    elif isinstance(spec, int | float) and not isinstance(spec, bool) and spec >= 0:
        if spec == 0:
            return GuidanceConfig()
        g = dataclasses.replace(recorded, scale=float(spec))
    else:
        raise ValueError(
            f"guidance: expected 'recorded', 'none', a scale >= 0 or a GuidanceConfig, got {spec!r}"
        )
    g = dataclasses.replace(g, route_noise=0.0, route_start=0.0)
    check_guidance_config(g)
    return g
