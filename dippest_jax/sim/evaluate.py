"""Closed-loop evaluation in simulation: the paper's Table I and its Sec. V-A ablations
(arXiv 2405.19232), thousands of episodes a cell, in either world (:mod:`mjx_env.world`).

Methods, on the same scenes with the same seeds (episode ``i`` of a setting has the same scene
and the same planner key whichever method, view or image size runs it):

- ``dippest``: the global plan on frame 0, then DiPPeST's local plan every frame (Sec. IV-B),
  deprojected onto the floor with the depth image (eq. 8) and walked by the follower;
- ``dipper_only``: the frame-0 global plan, deprojected once, followed open loop (no local
  replanning);
- ``line``: the straight start-goal line, same follower;
- ``oracle``: the exact shortest path on the true top-down occupancy (obstacle footprints at the
  current time, inflated by the robot's radius and a margin) from the robot to the goal, remade
  every frame (:mod:`dippest_jax.training.data.shortest`), same follower;
- ``dwa``: the dynamic window approach on the depth image, a classical local planner
  (:mod:`dippest_jax.sim.dwa`): every frame the arc that keeps clear of what the camera sees and
  ends nearest the goal, same follower.

An episode runs ``seconds`` of simulated time, planning ``plan_hz`` times a second and walking
``1 / (plan_hz * dt)`` control steps on each plan. It ends early when the robot reaches the goal,
falls, its physics fails, or its plan is not finite (the cause is recorded; the other episodes of
the batch run on). Collision avoidance (CA: no contact in the episode), goal reaching (GR) and
their mean (mSR) are reported with 95 % confidence intervals (Wilson's for CA and GR, the normal
one for mSR); falls, physics failures and non-finite plans apart.

The work runs as *cells* (a method on a setting, camera view and image size) of *chunks* of
episodes; each finished chunk is written to ``out/chunks`` at once, so a run killed and started
again with the same arguments resumes where it stopped, redoing nothing it had finished.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from dippest_jax.diffusion.guidance import GuidanceConfig
from dippest_jax.planning import dippest
from dippest_jax.planning.dippest import DiPPeSTConfig
from dippest_jax.planning.lk import LKConfig
from dippest_jax.sim.dwa import DWAConfig, dwa_path, empty_memory
from dippest_jax.sim.names import ABLATIONS, METHODS, SETTINGS, VIEWS, WORLDS
from dippest_jax.sim.planned import (
    TRACKERS,
    PlannedConfig,
    batch_configs,
    floor_path,
    hold,
    planner_view,
    start,
    tracks,
    walkable,
)
from dippest_jax.training.data.shortest import distance_field, extract_path, resample
from mjx_env import world as W
from mjx_env.follower import FollowerConfig, follow
from mjx_env.kinematic import obstacle_clearance
from mjx_env.registry import CAMERA_VIEWS, make_env
from mjx_env.scene import SceneConfig, scene_at

METHOD_NAMES = {
    "dippest": "DiPPeST",
    "dipper_only": "DiPPeR only",
    "line": "straight line",
    "oracle": "oracle (exact, true map)",
    "dwa": "DWA (depth image)",
}
# ROI pixel variance in percent (200 * px_var: eq. (5)'s mean channel std as a share of the
# largest a std of 8-bit values can be, 127.5), binned as in the paper's Sec. V-A
ROI_BINS = (0.0, 10.0, 20.0, 30.0, 50.0, 80.0, 100.0)
# the coloured scenes of the ROI-variance study: more floor pads, in colours far from the floor's
COLOURFUL = {"n_pads": 8, "pad_contrast": (0.0, 0.8)}
RESULT_KEYS = (
    "collided",
    "reached",
    "fell",
    "failed",
    "plan_failed",
    "time_to_goal",
    "path_length",
    "time",
    "px_var",
    "valid_rate",
)


@dataclass(frozen=True)
class OracleConfig:
    cell: float = 0.1  # m: the occupancy grid's cell
    margin: float = 0.05  # m of clearance beyond the robot's radius
    border: float = 1.0  # m of free floor around the scene's arena


FALLBACKS = ("keep", "stop", "floor")


@dataclass(frozen=True)
class PlannerKnobs:
    """The DiPPeST settings of the run (the rest are :class:`DiPPeSTConfig`'s defaults)."""

    scheduler: str = "ddim"
    steps: int = 10
    replans: int = 3
    horizon_buckets: tuple[int, ...] | None = None  # None: the checkpoint's training horizons
    global_horizon: int | None = None  # None: the largest bucket
    n_waypoints: int = 16
    lk_window: int | None = None  # None: LKConfig's
    lk_levels: int | None = None
    # warm-started replanning: each frame denoises this many steps from the previous plan
    # (DiPPeSTConfig.warm_steps; None: from pure noise, as the paper)
    warm_steps: int | None = None
    # obstacle-cost guidance of every frame's candidates (dippest.frame_guidance): "none" (the
    # paper's sampler; the default), "recorded" (the checkpoint's own, as `dippest plan`
    # samples with it; off for a checkpoint that records none), a scale, or a GuidanceConfig
    guidance: object = "none"
    # the frame-0 global plan's guidance (PlannedConfig.global_guidance), the same forms; None:
    # the same as ``guidance``
    global_guidance: object = None
    # what a frame with no valid candidate walks: "keep" (DiPPeSTConfig.fallback: the previous
    # valid plan, moved with the image), "stop" (stand still and plan again next frame) or
    # "floor" (the last valid plan's floor points where they were deprojected, at first the
    # global plan's: PlannedConfig.hold_floor)
    fallback: str = "keep"
    # where a local candidate must keep to px_int's intensities (DiPPeSTConfig.check_region):
    # "roi" (inside the ROI box too) or "frame"
    check_region: str = "roi"
    # how each frame finds the waypoints and the goal (PlannedConfig.tracker): "lk" (the
    # paper's) or "odometry" (from the robot's pose; an extension)
    tracker: str = "lk"
    # DiPPeST's robot turns in place toward the goal when the goal's bearing exceeds this
    # (rad; FollowerConfig.goal_turn, an extension), keeping it in the camera's view; None: off
    goal_turn: float | None = None

    def __post_init__(self):
        FollowerConfig(goal_turn=self.goal_turn)  # a bad value fails here
        if self.tracker not in TRACKERS:
            raise ValueError(f"tracker: expected one of {TRACKERS}, got {self.tracker!r}")
        dippest.frame_guidance(GuidanceConfig(), self.guidance)  # a bad value fails here
        if self.global_guidance is not None:
            dippest.frame_guidance(GuidanceConfig(), self.global_guidance)
        if self.fallback not in FALLBACKS:
            raise ValueError(f"fallback: expected one of {FALLBACKS}, got {self.fallback!r}")
        if self.check_region not in ("roi", "frame"):
            raise ValueError(f"check_region: expected 'roi' or 'frame', got {self.check_region!r}")


@dataclass(frozen=True)
class Cell:
    """A method on one setting (scene preset), camera view and image size (W, H); ``colourful``:
    the ROI-variance study's coloured scenes."""

    method: str
    setting: str
    view: str = "robot_eye"
    resolution: tuple[int, int] = (100, 100)
    colourful: bool = False

    @property
    def id(self) -> str:
        w, h = self.resolution
        return (
            f"{self.method}-{self.setting}{'-colour' if self.colourful else ''}-{self.view}-{w}x{h}"
        )


@dataclass(frozen=True)
class SimEvalConfig:
    world: str = "kinematic"  # or "legged" (the trained Go1 policy walking in MJX)
    episodes: int = 1024  # per Table I cell
    ablation_episodes: int = 256  # per ablation cell
    chunk: int = 256  # episodes run at once (at 100x100; larger images run fewer at once)
    methods: tuple[str, ...] = METHODS
    settings: tuple[str, ...] = SETTINGS
    ablations: tuple[str, ...] = ABLATIONS
    ablation_setting: str = "static_medium"
    views: tuple[str, ...] = VIEWS
    sizes: tuple[tuple[int, int], ...] = ((100, 100), (640, 480), (1280, 720))  # (W, H)
    resolution: tuple[int, int] = (100, 100)  # the head camera of Table I (W, H)
    # static obstacles put on each scene's start-goal segment (mjx_env.scene.SceneConfig's
    # blockers): the presets keep a passage along it free, so without them the straight line
    # reaches the goal; with them every method must detour
    blockers: int = 1
    # 0: blockers of 0.6-1.0 m, which hide the goal from the head camera; > 0: boxes this many
    # m tall (SceneConfig.blocker_height; 0.1 keeps the goal in the robot eye's view)
    blocker_height: float = 0.0
    # m by which DiPPeST's and DiPPeR's camera images widen every obstacle (from the depth
    # image; PlannedConfig.margin, an extension); 0 = off, the paper's planner
    margin: float = 0.0
    seconds: float = 30.0  # simulated time an episode may take
    plan_hz: float = 5.0  # planning frames a simulated second
    seed: int = 0
    videos: int = 2  # episodes of each Table I cell (method and setting) written as MP4
    planner: PlannerKnobs = field(default_factory=PlannerKnobs)
    follower: FollowerConfig = field(default_factory=FollowerConfig)
    oracle: OracleConfig = field(default_factory=OracleConfig)
    dwa: DWAConfig = field(default_factory=DWAConfig)

    def __post_init__(self):
        if self.world not in WORLDS:
            raise ValueError(f"world: expected one of {WORLDS}, got {self.world!r}")
        for name in ("episodes", "ablation_episodes", "chunk"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected an int >= 1, got {v!r}")
        if isinstance(self.videos, bool) or not isinstance(self.videos, int) or self.videos < 0:
            raise ValueError(f"videos: expected an int >= 0, got {self.videos!r}")
        lists = (
            ("methods", METHODS),
            ("settings", SETTINGS),
            ("ablations", ABLATIONS),
            ("views", tuple(CAMERA_VIEWS)),
        )
        for name, allowed in lists:
            vals = getattr(self, name)
            bad = [v for v in vals if v not in allowed]
            if bad or len(set(vals)) != len(vals):
                raise ValueError(
                    f"{name}: expected distinct names from {list(allowed)}, got {list(vals)}"
                )
        if not self.methods or not self.settings:
            raise ValueError("methods, settings: expected at least one of each")
        if self.ablation_setting not in SETTINGS:
            raise ValueError(
                f"ablation_setting: expected one of {list(SETTINGS)}, got {self.ablation_setting!r}"
            )
        for name, sizes in (("sizes", self.sizes), ("resolution", (self.resolution,))):
            for s in sizes:
                bad = [v for v in s if isinstance(v, bool) or not isinstance(v, int) or v < 16]
                if len(s) != 2 or bad:
                    raise ValueError(f"{name}: expected (W, H) ints >= 16, got {s!r}")
        b = self.blockers
        if isinstance(b, bool) or not isinstance(b, int) or b < 0:
            raise ValueError(f"blockers: expected an int >= 0, got {b!r}")
        bh = self.blocker_height
        if isinstance(bh, bool) or not isinstance(bh, int | float) or not 0 <= bh < 10:
            raise ValueError(f"blocker_height: expected 0 or a height in m (< 10), got {bh!r}")
        m = self.margin
        if isinstance(m, bool) or not isinstance(m, int | float) or not 0 <= m < 10:
            raise ValueError(f"margin: expected 0 or a distance in m (< 10), got {m!r}")
        if not (self.seconds > 0 and self.plan_hz > 0):
            raise ValueError(
                f"seconds, plan_hz: expected > 0, got {self.seconds!r}, {self.plan_hz!r}"
            )

    def cells(self) -> dict[Cell, int]:
        """Every cell the run needs, with its number of episodes (a cell two studies share, such
        as DiPPeST on the ablation setting at the robot's eye, runs once, as many episodes as the
        larger asks)."""
        out: dict[Cell, int] = {}

        def need(c: Cell, n: int):
            out[c] = max(out.get(c, 0), n)

        for s in self.settings:
            for m in self.methods:
                need(Cell(m, s, resolution=self.resolution), self.episodes)
        a, n = self.ablation_setting, self.ablation_episodes
        if "roi_variance" in self.ablations:
            need(Cell("dippest", a, resolution=self.resolution, colourful=True), n)
        if "view" in self.ablations:
            for v in self.views:
                need(Cell("dippest", a, view=v, resolution=self.resolution), n)
        if "size" in self.ablations:
            for r in self.sizes:
                need(Cell("dippest", a, resolution=tuple(r)), n)
        return out

    def chunk_for(self, cell: Cell) -> int:
        """Episodes of ``cell`` run at once: ``chunk`` at 100x100 pixels, fewer for larger images
        (the same number of rendered pixels), at least one."""
        w, h = cell.resolution
        return max(1, min(self.chunk, self.chunk * 10_000 // (w * h)))

    def to_record(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


# ---------------------------------------------------------------------------------------------
# statistics


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of a proportion k / n."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def mean_ci(x, z: float = 1.96) -> tuple[float, float, float]:
    """(mean, low, high): the normal 95 % interval of a mean, clipped to [0, 1]."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return (float("nan"),) * 3
    m = float(x.mean())
    h = z * float(x.std(ddof=1)) / math.sqrt(x.size) if x.size > 1 else 0.0
    return (m, max(0.0, m - h), min(1.0, m + h))


def summarise(rec: dict) -> dict:
    """Per-episode records (arrays of :data:`RESULT_KEYS`) -> the cell's rates with intervals."""
    n = int(len(rec["collided"]))
    ca = ~rec["collided"].astype(bool)
    gr = rec["reached"].astype(bool)
    out = {"n": n}
    for name, v in (("ca", ca), ("gr", gr), ("sr", ca & gr)):
        lo, hi = wilson(int(v.sum()), n)
        out[name], out[f"{name}_ci"] = (float(v.mean()) if n else float("nan")), [lo, hi]
    m, lo, hi = mean_ci((ca.astype(float) + gr.astype(float)) / 2)
    out["msr"], out["msr_ci"] = m, [lo, hi]
    for name in ("fell", "failed", "plan_failed"):
        out[name] = int(rec[name].astype(bool).sum())
    # the share of an episode's frames whose local plan passed the validity check (1 for the
    # methods without one), averaged over the episodes
    vr = rec.get("valid_rate")
    out["valid_rate"] = float(np.mean(vr)) if vr is not None and n else float("nan")
    t = rec["time_to_goal"][gr]
    out["time_to_goal_s"] = float(t.mean()) if t.size else float("nan")
    out["path_length_m"] = float(rec["path_length"][gr].mean()) if gr.any() else float("nan")
    return out


def roi_bins(rec: dict, bins=ROI_BINS) -> list[dict]:
    """Success in each bin of the episodes' mean ROI pixel variance (percent)."""
    pct = 200.0 * rec["px_var"]
    out = []
    for lo, hi in zip(bins[:-1], bins[1:], strict=True):
        sel = (pct >= lo) & ((pct < hi) | ((hi == bins[-1]) & (pct <= hi)))
        s = summarise({k: v[sel] for k, v in rec.items()})
        out.append({"bin": [lo, hi], **s})
    return out


# ---------------------------------------------------------------------------------------------
# the closed loop of one method, batched


@flax.struct.dataclass
class Tally:
    """What an episode's frames add up (per environment): the ROI pixel variance, the frames
    planned and the valid plans among them, and whether a plan was not finite."""

    px_var: jax.Array
    frames: jax.Array
    valid: jax.Array
    plan_failed: jax.Array


def _tally(n: int) -> Tally:
    z = jnp.zeros(n)
    return Tally(z, z, z, jnp.zeros(n, bool))


def oracle_grid(ocfg: OracleConfig, arena: float):
    """The occupancy grid's (origin [2] m, shape (nx, ny)) covering the arena and its border."""
    x0, y0 = -ocfg.border, -arena / 2 - ocfg.border
    nx = int(math.ceil((arena + 2 * ocfg.border) / ocfg.cell))
    ny = int(math.ceil((arena + 2 * ocfg.border) / ocfg.cell))
    return np.array([x0, y0], np.float32), (nx, ny)


def oracle_path(ocfg: OracleConfig, env_cfg, env: W.State, n_points: int):
    """The exact shortest path (8-connected, no corner cutting) on the scene's true top-down
    occupancy at this time, from the robot's cell to the goal's, as ``n_points`` floor points
    [n_points, 2]; where the goal cannot be reached, the straight line to it."""
    origin, (nx, ny) = oracle_grid(ocfg, env_cfg.scene.arena)
    sc = scene_at(env.scene, env.time)
    xs = origin[0] + (jnp.arange(nx) + 0.5) * ocfg.cell
    ys = origin[1] + (jnp.arange(ny) + 0.5) * ocfg.cell
    pts = jnp.stack(jnp.meshgrid(xs, ys), -1).reshape(-1, 2)  # row-major: [ny * nx, 2]
    clear = jax.vmap(lambda p: obstacle_clearance(sc, p))(pts).reshape(ny, nx)
    free = clear > env_cfg.robot_radius + ocfg.margin
    cell = lambda p: jnp.clip(
        jnp.floor((p - origin) / ocfg.cell).astype(jnp.int32), 0, jnp.array([nx - 1, ny - 1])
    )
    s_c, g_c = cell(env.pose[:2]), cell(sc.goal)
    free = free.at[s_c[1], s_c[0]].set(True).at[g_c[1], g_c[0]].set(True)
    max_len = nx + ny
    dist = distance_field(free, g_c, max_len)
    cells, n_cells = extract_path(free, dist, s_c, max_len)
    path, _, _ = resample(cells, n_cells, n_points)
    xy = origin + (path + 0.5) * ocfg.cell
    line = _line(env.pose[:2], sc.goal, n_points)
    return jnp.where(jnp.isfinite(dist[s_c[1], s_c[0]]), xy, line)


def _line(a, b, n: int):
    return a + jnp.linspace(0.0, 1.0, n)[:, None] * (b - a)


def _method(world, method: str, pcfg: PlannedConfig, cfg: SimEvalConfig, n_envs: int):
    """(init(params, global_params, env, key) -> carry, plan(params, carry, env) -> (carry,
    path_xy [T, 2], path_ok [T], info), batched) for ``method``: ``init`` of one environment,
    ``plan`` of one environment (``batched`` False) or of the whole batch (True); info: px_var,
    valid, finite (the plan's)."""
    t = pcfg.planner.t_max
    env_cfg = W.env_config(world)
    c_init, c_step = batch_configs(pcfg, n_envs)
    ones = jnp.ones(t, bool)
    no_info = lambda finite: {"px_var": jnp.nan, "valid": jnp.array(True), "finite": finite}

    if method == "dippest":

        def init(params, g_params, env, key):  # the carry: the closed loop's state less env
            return start(world, c_init, g_params, env, key).replace(env=None)

        def plan(params, carry, envs):  # the whole batch: dippest.step_batch groups buckets
            rgb, depth = jax.vmap(partial(planner_view, world, c_step))(envs)
            tracked = None
            if c_step.tracker != "lk":
                tracked = jax.vmap(partial(tracks, world, c_step))(envs, carry)
            states, lp = dippest.step_batch(c_step.planner, params, carry.planner, rgb, tracked)
            xy, ok = jax.vmap(partial(floor_path, world))(envs, lp.path, depth)
            ok = walkable(c_step.planner, ok, lp.valid)
            xy, ok, held_xy, held_ok = hold(c_step, xy, ok, lp.valid, carry.held_xy, carry.held_ok)
            carry = carry.replace(planner=states, held_xy=held_xy, held_ok=held_ok)
            info = {
                "px_var": lp.px_var,
                "valid": lp.valid,
                "finite": jnp.all(jnp.isfinite(lp.path), axis=(1, 2)),
            }
            return carry, xy, ok, info

        return init, plan, True

    elif method == "dipper_only":

        def init(params, g_params, env, key):
            gp = start(world, c_init, g_params, env, key).planner.global_path
            _, depth = W.observe(world, env)
            xy, ok = floor_path(world, env, gp, depth)
            return xy, ok, jnp.all(jnp.isfinite(gp))

        def plan(params, carry, env):
            xy, ok, finite = carry
            return carry, xy, ok, no_info(finite)

    elif method == "line":

        def init(params, g_params, env, key):
            return _line(env.scene.start[:2], env.scene.goal, t)

        def plan(params, carry, env):
            return carry, carry, ones, no_info(jnp.array(True))

    elif method == "oracle":

        def init(params, g_params, env, key):
            return jnp.zeros(())

        def plan(params, carry, env):
            return carry, oracle_path(cfg.oracle, env_cfg, env, t), ones, no_info(jnp.array(True))

    elif method == "dwa":

        def init(params, g_params, env, key):
            return empty_memory(cfg.dwa, env_cfg.camera)

        def plan(params, carry, env):
            _, depth = W.observe(world, env)
            xy, carry = dwa_path(
                cfg.dwa,
                env_cfg.camera,
                W.camera_pose(world, env),
                depth,
                env.pose[:2],
                env.pose[2],
                env.scene.goal,
                env_cfg.robot_radius,
                t,
                carry,
            )
            return carry, xy, ones, no_info(jnp.array(True))

    else:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    return init, plan, False


def method_follower(pcfg: PlannedConfig, method: str) -> FollowerConfig:
    """The follower that walks ``method``'s plans: ``pcfg.follower``, whose goal turn (keeping
    the goal in the camera's view) is for DiPPeST's image plans only."""
    if method == "dippest":
        return pcfg.follower
    return dataclasses.replace(pcfg.follower, goal_turn=None)


def global_guidance(cfg: SimEvalConfig, planner, global_planner=None) -> GuidanceConfig | None:
    """The frame-0 global plan's guidance of the run (None: the same as the local frames'),
    from the network that plans it."""
    if cfg.planner.global_guidance is None:
        return None
    src = planner if global_planner is None else global_planner
    return dippest.frame_guidance(src.guidance, cfg.planner.global_guidance)


def make_episode_fns(world, method: str, pcfg: PlannedConfig, cfg: SimEvalConfig, n_envs: int):
    """The jitted batch functions of ``method`` in ``world`` for ``n_envs`` environments:
    (init(params, global_params, envs, keys) -> (carry, Tally),
    plan(params, envs, carry, tally) -> (envs, carry, path_xy [E, T, 2], path_ok [E, T], tally),
    walk(envs, path_xy, path_ok) -> envs after ``pcfg.steps_per_frame`` control steps).
    ``plan`` ends (``done``) the episodes whose plan is not finite and records it."""
    init_one, plan_fn, batched = _method(world, method, pcfg, cfg, n_envs)
    plan_all = plan_fn if batched else jax.vmap(plan_fn, (None, 0, 0))

    def init(params, g_params, envs, keys):
        carry = jax.vmap(init_one, (None, None, 0, 0))(params, g_params, envs, keys)
        return carry, _tally(keys.shape[0])

    def plan(params, envs, carry, tally):
        carry, xy, ok, info = plan_all(params, carry, envs)
        live = ~envs.done
        bad = live & ~info["finite"]
        tally = Tally(
            px_var=tally.px_var + jnp.where(live, info["px_var"], 0.0),
            frames=tally.frames + live,
            valid=tally.valid + (live & info["valid"]),
            plan_failed=tally.plan_failed | bad,
        )
        return envs.replace(done=envs.done | bad), carry, xy, ok, tally

    fol = method_follower(pcfg, method)

    def walk_one(env, xy, ok):
        def body(e, _):
            twist = follow(fol, xy, ok, e.pose[:2], e.pose[2], e.scene.goal)
            return W.step(world, e, twist), None

        return jax.lax.scan(body, env, None, length=pcfg.steps_per_frame)[0]

    return jax.jit(init), jax.jit(plan), jax.jit(jax.vmap(walk_one))


def records(envs: W.State, tally: Tally) -> dict:
    """The per-episode record (numpy arrays of :data:`RESULT_KEYS`) of finished episodes."""
    m = jax.device_get(envs.metrics)
    t = jax.device_get(tally)
    frames = np.maximum(np.asarray(t.frames), 1)
    px = np.where(np.asarray(t.frames) > 0, np.asarray(t.px_var) / frames, np.nan)
    return {
        "collided": np.asarray(m["collided"], bool),
        "reached": np.asarray(m["reached"], bool),
        "fell": np.asarray(m["fell"], bool),
        "failed": np.asarray(m["failed"], bool),
        "plan_failed": np.asarray(t.plan_failed, bool),
        "time_to_goal": np.asarray(m["time_to_goal"], np.float32),
        "path_length": np.asarray(m["path_length"], np.float32),
        "time": np.asarray(jax.device_get(envs.time), np.float32),
        "px_var": px.astype(np.float32),
        "valid_rate": (np.asarray(t.valid) / frames).astype(np.float32),
    }


# ---------------------------------------------------------------------------------------------
# the run: cells of chunks, resumable


def cell_env(cfg: SimEvalConfig, cell: Cell):
    """The :class:`mjx_env.kinematic.EnvConfig` of a cell (its scene preset, camera view and
    image size; an episode lasts ``cfg.seconds``)."""
    mode = "kinematic" if cfg.world == "kinematic" else "policy"
    env_cfg = make_env(
        f"{mode}_{cell.setting}", view=cell.view, resolution=cell.resolution, max_time=cfg.seconds
    )
    scene = dataclasses.replace(
        env_cfg.scene, blockers=cfg.blockers, blocker_height=float(cfg.blocker_height)
    )
    if cell.colourful:
        scene = dataclasses.replace(scene, **COLOURFUL)
    return dataclasses.replace(env_cfg, scene=scene)


def _shared_env(env_cfg):
    """``env_cfg`` with the scene preset's randomisation taken out: what planning and walking
    read of a world does not depend on it (the scene is in the state), so the settings share
    one compiled program."""
    sc = env_cfg.scene
    return dataclasses.replace(
        env_cfg, scene=SceneConfig(arena=sc.arena, goal_radius=sc.goal_radius)
    )


def planned_config(cfg: SimEvalConfig, planner, env_cfg, global_planner=None) -> PlannedConfig:
    """The closed loop's config for a cell's camera: DiPPeST with ``cfg.planner``'s settings on
    ``planner``'s network, planning ``cfg.plan_hz`` times a simulated second."""
    k = cfg.planner
    lk = LKConfig()
    if k.lk_window is not None:
        lk = dataclasses.replace(lk, win_size=k.lk_window)
    if k.lk_levels is not None:
        lk = dataclasses.replace(lk, max_level=k.lk_levels)
    buckets = k.horizon_buckets or planner.horizon_buckets or DiPPeSTConfig.horizon_buckets
    d = DiPPeSTConfig(
        model=planner.cfg,
        schedule=planner.schedule,
        lk=lk,
        n_waypoints=k.n_waypoints,
        horizon_buckets=tuple(buckets),
        global_horizon=k.global_horizon or max(buckets),
        scheduler=k.scheduler,
        steps=k.steps,
        replans=k.replans,
        warm_steps=k.warm_steps,
        fallback="keep" if k.fallback == "floor" else k.fallback,
        check_region=k.check_region,
        frame_hw=(env_cfg.camera.height, env_cfg.camera.width),
        guidance=dippest.frame_guidance(planner.guidance, k.guidance),
    )
    spf = max(1, int(round(1.0 / (cfg.plan_hz * env_cfg.dt))))
    return PlannedConfig(
        planner=d,
        n_frames=int(math.ceil(cfg.seconds / (spf * env_cfg.dt) - 1e-9)),
        steps_per_frame=spf,
        follower=dataclasses.replace(cfg.follower, goal_turn=k.goal_turn),
        global_model=None if global_planner is None else global_planner.cfg,
        global_schedule=None if global_planner is None else global_planner.schedule,
        margin=float(cfg.margin),
        global_guidance=global_guidance(cfg, planner, global_planner),
        hold_floor=k.fallback == "floor",
        tracker=k.tracker,
    )


def episode_keys(seed: int, cell: Cell, first: int, n: int):
    """(scene keys [n], planner keys [n]) of episodes first .. first + n - 1 of the cell's
    setting: the same for every method, view and image size on that setting."""
    s = SETTINGS.index(cell.setting) + (len(SETTINGS) if cell.colourful else 0)
    base = jax.random.fold_in(jax.random.key(seed), s)
    idx = jnp.arange(first, first + n)
    k_env, k_plan = jax.random.fold_in(base, 0), jax.random.fold_in(base, 1)
    return (
        jax.vmap(lambda i: jax.random.fold_in(k_env, i))(idx),
        jax.vmap(lambda i: jax.random.fold_in(k_plan, i))(idx),
    )


def _fmt_s(s: float) -> str:
    s = max(0, int(round(s)))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _save_npz(path: Path, **arrays) -> None:
    """Write atomically (a killed run leaves no half-written chunk)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)


def _check_out(out: Path, record: dict) -> None:
    f = out / "config.json"
    if f.is_file():
        old = json.loads(f.read_text())
        if old != record:
            flat = lambda r: {**r.get("config", {}), "sources": r.get("sources")}
            a, b = flat(old), flat(record)
            diff = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
            raise ValueError(
                f"out: {out} holds a run with other settings ({', '.join(diff)}); give another "
                "folder, or the same arguments to resume it"
            )
    else:
        out.mkdir(parents=True, exist_ok=True)
        f.write_text(json.dumps(record, indent=1))


def run_sim_eval(
    cfg: SimEvalConfig,
    planner,
    out,
    policy=None,
    global_planner=None,
    sources: dict | None = None,
    progress=print,
    stop_after: int | None = None,
    report_only: bool = False,
) -> dict | None:
    """Run every cell of ``cfg`` (:meth:`SimEvalConfig.cells`) and write ``out``: chunks/ (one
    file a finished chunk), results.json, table.md, the ablation plots (roi_variance.png,
    view.png, size.png) and videos/. ``planner``: a :class:`dippest_jax.planning.planner.Planner`
    (its network plans; ``global_planner``'s, when given, plans the first frame); ``policy``:
    the legged world's policy (``mjx_env.legged.load_policy``); ``sources``: what they were
    loaded from, recorded so a resumed run checks it continues the same one.

    A folder that already holds chunks of the same run resumes it; one of another run is an
    error. ``stop_after``: run at most this many chunks now, then return None (tests, and runs
    split across time limits). ``report_only``: run nothing; write the results of the chunks
    finished so far (a cell with none is left out; the results say ``"partial"`` and each cell
    its finished and planned episodes). -> the results (also in results.json)."""
    if cfg.world == "legged" and policy is None:
        raise ValueError(
            "policy: the legged world needs the Go1 policy (mjx_env.legged.load_policy)"
        )
    out = Path(out)
    if report_only and not (out / "config.json").is_file():
        raise ValueError(f"out: {out} holds no run to report (no config.json)")
    _check_out(out, {"config": cfg.to_record(), "sources": dict(sources or {})})
    base_world = None
    if cfg.world == "legged":
        from mjx_env.legged import make_world

        base_world = make_world(cell_env(cfg, Cell("line", SETTINGS[0])), policy)

    def world_of(env_cfg):
        return env_cfg if base_world is None else dataclasses.replace(base_world, env=env_cfg)

    cells = cfg.cells()
    total = sum(cells.values())
    fns: dict = {}
    done_eps, ran_eps, ran_s, ran_chunks = 0, 0, 0.0, 0
    devices: set[str] = set()  # the cards the chunks ran on
    here = device_name()
    per_cell: dict[Cell, dict] = {}
    for cell, n_eps in cells.items():
        env_cfg = cell_env(cfg, cell)
        chunk = cfg.chunk_for(cell)
        pcfg = planned_config(cfg, planner, env_cfg, global_planner)
        parts, timing = [], []
        for first in range(0, n_eps, chunk):
            f = out / "chunks" / cell.id / f"{first:06d}.npz"
            if f.is_file():
                with np.load(f) as z:
                    parts.append({k: z[k][: min(chunk, n_eps - first)] for k in RESULT_KEYS})
                    timing.append({k: float(z[k]) for k in ("wall_s", "env_frames", "compiled")})
                    devices.add(str(z["device"]) if "device" in z else UNRECORDED_DEVICE)
                done_eps += len(parts[-1]["collided"])
                continue
            if report_only:
                break
            if stop_after is not None and ran_chunks >= stop_after:
                progress(f"stopped after {ran_chunks} chunks; run again to resume")
                return None
            shared = world_of(_shared_env(env_cfg))
            key_r = ("reset", cell.setting, cell.colourful, chunk)
            key_m = (cell.method, cell.view, tuple(cell.resolution), chunk)
            compiled = key_m not in fns
            if key_r not in fns:
                w_r = world_of(env_cfg)
                fns[key_r] = jax.jit(jax.vmap(lambda k, w_r=w_r: W.reset(w_r, k)))
            if compiled:
                fns[key_m] = make_episode_fns(shared, cell.method, pcfg, cfg, chunk)
            init_f, plan_f, walk_f = fns[key_m]
            # one walking program for every cell: walking reads no camera and no scene preset
            walk_f = fns.setdefault(("walk", chunk, method_follower(pcfg, cell.method)), walk_f)
            k_env, k_plan = episode_keys(cfg.seed, cell, first, chunk)
            rec_k = min(cfg.videos, chunk, n_eps) if first == 0 and _in_table(cfg, cell) else 0
            t0 = time.perf_counter()
            envs = fns[key_r](k_env)
            g = planner.params if global_planner is None else global_planner.params
            carry, tally = init_f(planner.params, g, envs, k_plan)
            frames_run, video, shown = 0, [], time.perf_counter()
            for i in range(pcfg.n_frames):
                if time.perf_counter() - shown > 30:
                    shown = time.perf_counter()
                    ended = int(jnp.sum(envs.done))
                    progress(
                        f"  {cell.id}, episodes {first}-{first + chunk - 1}: frame "
                        f"{i}/{pcfg.n_frames}, {ended} of {chunk} ended"
                    )
                envs, carry, xy, ok, tally = plan_f(planner.params, envs, carry, tally)
                if rec_k:
                    snap = (envs.pose, envs.time, xy, ok)
                    video.append(jax.device_get(jax.tree.map(lambda a, k=rec_k: a[:k], snap)))
                envs = walk_f(envs, xy, ok)
                frames_run = i + 1
                if (i + 1) % 10 == 0 and bool(jnp.all(envs.done)):
                    break
            rec = records(envs, tally)
            wall = time.perf_counter() - t0
            keep = min(chunk, n_eps - first)
            rec = {k: v[:keep] for k, v in rec.items()}
            t_rec = {
                "wall_s": wall,
                "env_frames": float(frames_run * chunk),
                "compiled": float(compiled),
            }
            _save_npz(f, **rec, **{k: np.float64(v) for k, v in t_rec.items()}, device=here)
            devices.add(here)
            parts.append(rec)
            timing.append(t_rec)
            if rec_k:
                _write_videos(out, cfg, cell, env_cfg, envs, video, rec_k)
            done_eps += keep
            ran_eps += keep
            ran_s += wall
            ran_chunks += 1
            rate = ran_eps / max(ran_s, 1e-9)
            progress(
                f"[{done_eps}/{total} episodes] {cell.id}: {first + keep}/{n_eps} "
                f"({frames_run} frames, {wall:.1f} s{', compiling' if compiled else ''}); "
                f"{rate:.{1 if rate >= 1 else 3}f} episodes/s, "
                f"~{_fmt_s((total - done_eps) / rate)} left"
            )
        if not parts:  # report_only: a cell not started
            continue
        rec = {k: np.concatenate([p[k] for p in parts]) for k in RESULT_KEYS}
        per_cell[cell] = {"records": rec, "timing": timing, "planned": n_eps}
    results = report(cfg, per_cell, sources)
    if devices:
        results["device"] = ", ".join(sorted(devices))
    if report_only:
        results["partial"] = {"episodes": done_eps, "planned": total}
    g = dippest.frame_guidance(planner.guidance, cfg.planner.guidance)
    as_json = lambda g: json.loads(json.dumps(dataclasses.asdict(g))) if g.on else None
    results["guidance"] = as_json(g)
    g0 = global_guidance(cfg, planner, global_planner)
    if g0 is not None:
        results["global_guidance"] = as_json(g0)
    write_outputs(out, cfg, results)
    return results


def _write_videos(out: Path, cfg: SimEvalConfig, cell: Cell, env_cfg, final, frames, k: int):
    """MP4s (and a 4-frame PNG sheet) of the first ``k`` episodes of a chunk, each frame with the
    path the robot walked then; ``frames``: per planning frame, (pose, time, path_xy, path_ok)
    of those episodes."""
    from dippest_jax.io.viz import frame_sheet, save_png
    from mjx_env.video import write_episode

    poses, times, xys, oks = (np.stack(a) for a in zip(*frames, strict=True))
    fps = max(1, int(round(cfg.plan_hz)))
    for e in range(k):
        last = jax.tree.map(lambda a, e=e: a[e], final).replace(physics=None, key=None)
        n = len(times)
        live = [i for i in range(n) if i == 0 or times[i, e] > times[i - 1, e]]
        at = lambda i, e=e, last=last: last.replace(pose=poses[i, e], time=times[i, e])
        states = [at(i) for i in live] + [last]
        paths = np.concatenate([xys[live, e], xys[live[-1:], e]])
        ok = np.concatenate([oks[live, e], oks[live[-1:], e]])
        f = out / "videos" / f"{cell.method}-{cell.setting}-{e}.mp4"
        pics = write_episode(env_cfg, states, f, path_xy=paths, path_ok=ok, fps=fps)
        save_png(f.with_suffix(".png"), frame_sheet(pics))


def _throughput(timing: list[dict]) -> dict:
    steady = [t for t in timing if not t["compiled"]] or timing
    wall = sum(t["wall_s"] for t in steady)
    frames = sum(t["env_frames"] for t in steady)
    return {
        "wall_s": sum(t["wall_s"] for t in timing),
        "env_frames_per_s": frames / wall if wall > 0 else float("nan"),
        "steady_chunks": len([t for t in timing if not t["compiled"]]),
    }


def _pool(per_cell: dict, cells) -> dict:
    recs = [per_cell[c]["records"] for c in cells]
    return {k: np.concatenate([r[k] for r in recs]) for k in RESULT_KEYS} if recs else None


UNRECORDED_DEVICE = "a card not recorded in its chunks"


def device_name() -> str:
    """The card the run used (for a CPU: its model and core count)."""
    dev = jax.devices()[0]
    if dev.platform != "cpu":
        return dev.device_kind
    model = platform.processor() or "CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores (CPU)"


def report(cfg: SimEvalConfig, per_cell: dict, sources: dict | None = None) -> dict:
    """The run's results: every cell's rates, Table I (static and dynamic settings pooled per
    method) and the ablations."""
    cells = []
    for c, v in per_cell.items():
        s = summarise(v["records"])
        eps = s["n"] / max(sum(t["wall_s"] for t in v["timing"]), 1e-9)
        tp = _throughput(v["timing"])
        planned = v.get("planned", s["n"])
        cells.append(
            {"id": c.id, **dataclasses.asdict(c), **s, **tp, "episodes_per_s": eps}
            | ({"planned": planned} if planned != s["n"] else {})
        )
    table = {}
    main = [c for c in per_cell if _in_table(cfg, c)]
    for m in cfg.methods:
        row = {}
        for kind, pre in (("s", "static"), ("d", "dynamic")):
            rec = _pool(per_cell, [c for c in main if c.method == m and c.setting.startswith(pre)])
            if rec is None:
                continue
            s = summarise(rec)
            row[f"{kind}CA"] = [s["ca"], *s["ca_ci"]]
            row[f"{kind}GR"] = [s["gr"], *s["gr_ci"]]
        rec = _pool(per_cell, [c for c in main if c.method == m])
        if rec is None:  # a partial report: no cell of this method finished yet
            continue
        s = summarise(rec)
        parts = [row[k][0] for k in ("sCA", "sGR", "dCA", "dGR") if k in row]
        score = (~rec["collided"].astype(bool)).astype(float) + rec["reached"].astype(float)
        row["mSR"] = [float(np.mean(parts)), *mean_ci(score / 2)[1:]]
        row["SR"] = [s["sr"], *s["sr_ci"]]
        row.update(falls=s["fell"], failed=s["failed"], plan_failed=s["plan_failed"], n=s["n"])
        table[m] = row
    abl = {}
    a = cfg.ablation_setting
    r0 = tuple(cfg.resolution)
    # (a partial report leaves out the cells not started)
    if (
        "roi_variance" in cfg.ablations
        and (c := Cell("dippest", a, resolution=r0, colourful=True)) in per_cell
    ):
        abl["roi_variance"] = roi_bins(per_cell[c]["records"])
    if "view" in cfg.ablations:
        cs = [(v, Cell("dippest", a, view=v, resolution=r0)) for v in cfg.views]
        abl["view"] = [
            {"view": v, **summarise(per_cell[c]["records"])} for v, c in cs if c in per_cell
        ]
    if "size" in cfg.ablations:
        cs = [(list(r), Cell("dippest", a, resolution=tuple(r))) for r in cfg.sizes]
        abl["size"] = [
            {"resolution": r, **summarise(per_cell[c]["records"])} for r, c in cs if c in per_cell
        ]
    return {
        "date": time.strftime("%Y-%m-%d"),
        "device": device_name(),
        "config": cfg.to_record(),
        "sources": dict(sources or {}),
        "cells": cells,
        "table1": table,
        "ablations": abl,
    }


def _in_table(cfg: SimEvalConfig, cell: Cell) -> bool:
    """Whether ``cell`` is one of Table I's (the robot's eye at the table's image size)."""
    return (
        cell.view == "robot_eye"
        and not cell.colourful
        and tuple(cell.resolution) == tuple(cfg.resolution)
        and cell.setting in cfg.settings
        and cell.method in cfg.methods
    )


def _rates(r: dict) -> str:
    return f"{_pct([r['ca'], *r['ca_ci']])} | {_pct([r['gr'], *r['gr_ci']])}"


def _num(x: float) -> str:
    return f"{x:.1f}" if np.isfinite(x) else "–"


def _pct(v) -> str:
    x, lo, hi = v
    return "–" if not np.isfinite(x) else f"{100 * x:.1f} ({100 * lo:.0f}–{100 * hi:.0f})"


def _guidance_terms(g: dict) -> str:
    terms = [f"scale {g['scale']:g}"]
    terms += [f"{k} {g[k]:g}" for k in ("route", "progress") if g.get(k)]
    return f"{', '.join(terms)}, {g['iters']} band steps a denoising step"


def _guidance_line(g: dict | None, g0=False) -> str:
    """``g``: the local frames' guidance (None: off); ``g0``: the frame-0 global plan's (False:
    the same as ``g``; None: off)."""
    if not g:
        line = "DiPPeST samples without guidance (the paper's sampler)."
    else:
        line = (
            "DiPPeST's candidates are drawn with the checkpoint's obstacle-cost guidance "
            f"({_guidance_terms(g)})."
        )
    if g0 is False or g0 == g:
        return line
    if not g0:
        return line + " Its frame-0 global plan (and DiPPeR only's) samples without guidance."
    return (
        line + " Its frame-0 global plan (and DiPPeR only's) is drawn with obstacle-cost "
        f"guidance ({_guidance_terms(g0)})."
    )


def _valid(c: dict) -> str:
    """The share of frames with a valid local plan, in percent (DiPPeST's cells; "–" for the
    methods without a validity check and for runs that did not record it)."""
    v = c.get("valid_rate", float("nan"))
    return "–" if c["method"] != "dippest" or not math.isfinite(v) else f"{100 * v:.1f}"


def _blocker_words(cfg: dict) -> str:
    h = cfg.get("blocker_height", 0.0)
    return f" (boxes {h:g} m tall)" if cfg.get("blockers", 0) and h > 0 else ""


def _local_size_words(sources: dict) -> str:
    n = sources.get("local_size")
    return (
        f" Its local frames run the network on {n} px images (--local-size; the frame-0 global "
        "plan at the checkpoint's size)."
        if n
        else ""
    )


def _extension_words(cfg: dict) -> str:
    """The run's departures from the paper's closed loop, as a sentence ("" for none)."""
    words = []
    if cfg.get("margin", 0.0) > 0:
        words.append(f"obstacles widened by {cfg['margin']:g} m on the floor (--margin)")
    knobs = cfg.get("planner", {})
    if knobs.get("fallback", "keep") == "stop":
        words.append("a frame with no valid candidate stands still (--fallback stop)")
    if knobs.get("fallback", "keep") == "floor":
        words.append(
            "a frame with no valid candidate walks the last valid plan where it was put on the "
            "floor (--fallback floor)"
        )
    if knobs.get("goal_turn") is not None:
        words.append(
            f"DiPPeST's robot turns toward the goal beyond a bearing of {knobs['goal_turn']:g} "
            "rad (--goal-turn)"
        )
    if knobs.get("tracker", "lk") == "odometry":
        words.append("waypoints and goal tracked from the robot's pose (--tracker odometry)")
    if knobs.get("check_region", "roi") == "frame":
        words.append("candidates checked over the whole frame (--check-region frame)")
    return (" Extensions: " + "; ".join(words) + ".") if words else ""


def markdown(results: dict) -> str:
    cfg = results["config"]
    lines = [
        f"# Simulation evaluation ({cfg['world']} world), {results['date']}, {results['device']}",
        "",
        f"Episodes of {cfg['seconds']:g} s simulated, planning at {cfg['plan_hz']:g} Hz, "
        f"{cfg.get('blockers', 0)} obstacle(s) on each start-goal line"
        f"{_blocker_words(cfg)}; success in % with the "
        "95 % interval in brackets. CA: no collision; GR: goal reached; mSR: their mean (the "
        "paper's); SR: reached without a collision.",
        "",
        _guidance_line(results.get("guidance"), results.get("global_guidance", False))
        + _local_size_words(results.get("sources") or {})
        + _extension_words(cfg),
        "",
        *(
            [
                f"**Partial**: {results['partial']['episodes']} of "
                f"{results['partial']['planned']} episodes finished; a cell not started is left "
                "out, a cell not finished gives its finished episodes (of its planned ones).",
                "",
            ]
            if results.get("partial")
            else []
        ),
        "## Table I (static and dynamic settings pooled)",
        "",
        "| Method | sCA | sGR | dCA | dGR | mSR | SR | falls | episodes |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m, row in results["table1"].items():
        keys = ("sCA", "sGR", "dCA", "dGR", "mSR", "SR")
        cols = [_pct(row[k]) if k in row else "–" for k in keys]
        lines.append(f"| {METHOD_NAMES[m]} | {' | '.join(cols)} | {row['falls']} | {row['n']} |")
    lines += [
        "",
        "## Every cell",
        "",
        "| Method | setting | view | image | CA | GR | mSR | SR | falls | failed | plan not "
        "finite | valid plans | time to goal (s) | env-frames/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in results["cells"]:
        w, h = c["resolution"]
        setting = c["setting"] + (" (coloured)" if c["colourful"] else "")
        if "planned" in c:
            setting += f" ({c['n']} of {c['planned']} episodes)"
        lines.append(
            f"| {METHOD_NAMES[c['method']]} | {setting} | {c['view']} | {w}x{h} | {_rates(c)} | "
            f"{_pct([c['msr'], *c['msr_ci']])} | {_pct([c['sr'], *c['sr_ci']])} | {c['fell']} | "
            f"{c['failed']} | {c['plan_failed']} | {_valid(c)} | {_num(c['time_to_goal_s'])} | "
            f"{c['env_frames_per_s']:.0f} |"
        )
    abl = results["ablations"]
    if "roi_variance" in abl:
        lines += ["", "## Success against ROI pixel variance (DiPPeST, coloured scenes)", ""]
        lines += ["| ROI variance (%) | episodes | CA | GR |", "|---|---|---|---|"]
        for b in abl["roi_variance"]:
            lo, hi = b["bin"]
            lines.append(f"| {lo:g}–{hi:g} | {b['n']} | {_rates(b)} |")
    studies = (
        ("view", "camera point of view", lambda r: r["view"]),
        ("size", "input image size", lambda r: "x".join(map(str, r["resolution"]))),
    )
    for key, title, lab in studies:
        if key in abl:
            lines += ["", f"## Success against {title} (DiPPeST)", ""]
            lines += [f"| {title} | episodes | CA | GR |", "|---|---|---|---|"]
            lines += [f"| {lab(r)} | {r['n']} | {_rates(r)} |" for r in abl[key]]
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, cfg: SimEvalConfig, results: dict) -> None:
    """results.json, table.md and the ablation plots."""
    from dippest_jax.io.viz import bar_chart, save_png

    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "table.md").write_text(markdown(results))
    abl = results["ablations"]
    three = lambda r, k: (r[k], *r[f"{k}_ci"]) if r["n"] else (float("nan"),) * 3
    plots = {
        "roi_variance": ("ROI pixel variance (%)", lambda r: f"{r['bin'][0]:g}-{r['bin'][1]:g}"),
        "view": ("camera point of view", lambda r: r["view"]),
        "size": ("input image size", lambda r: "x".join(map(str, r["resolution"]))),
    }
    for key, (title, label) in plots.items():
        if key not in abl:
            continue
        rows = abl[key]
        img = bar_chart(
            f"DiPPeST success against {title} ({cfg.world}, {cfg.ablation_setting})",
            [f"{label(r)} (n={r['n']})" for r in rows],
            {
                "collision avoidance": [three(r, "ca") for r in rows],
                "goal reaching": [three(r, "gr") for r in rows],
            },
        )
        save_png(out / f"{key}.png", img)


__all__ = [
    "ABLATIONS",
    "METHODS",
    "Cell",
    "DWAConfig",
    "OracleConfig",
    "PlannerKnobs",
    "SimEvalConfig",
    "Tally",
    "make_episode_fns",
    "markdown",
    "oracle_path",
    "planned_config",
    "report",
    "run_sim_eval",
    "summarise",
    "wilson",
]
