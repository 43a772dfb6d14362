"""The closed loop with DiPPeST in it: the robots plan from their head cameras and walk the plans.

Each frame, for each environment: render the head camera (RGB-D); run one DiPPeST ``step``
(Sec. IV-B: LK tracking, waypoint, ROI, local goal, ps, DiPPeR, validity) on the RGB image;
deproject the local path's pixels onto the floor with the depth image and the camera intrinsics
(eq. 8); then walk it for ``steps_per_frame`` control steps with the velocity-command follower
(pure pursuit plus the twist correction that turns toward the global goal, Sec. IV-C). The first
frame plans the global path (``init``) toward the global goal's pixel.

One environment is written once (:func:`start`, :func:`frame`); :func:`make_planned_rollout`
vmaps it over environments, scans it over frames and jits the whole, so thousands of robots
plan and walk in one call. Under that vmap the planner's bucket switch samples every horizon
bucket for every environment and each keeps its own (``DiPPeSTConfig.batch_horizon="own"``'s
semantics: each environment plans exactly as it would alone); ``batch_horizon`` is not read.

The global goal's pixel: the goal on the floor, projected into the head camera and clamped into
the frame; a goal behind the camera (or level with it) maps to the top corner on its side, so
the plan heads toward it. Path pixels whose depth is not a finite positive distance (nothing
hit) are marked invalid and the follower skips them; with no valid point it stops.

Extensions of the paper's loop, each off by default (``PlannedConfig``; measured in
``docs/simulation.md``, "Getting round the box"): ``margin`` widens obstacles on the floor
before planning; ``global_guidance`` draws the frame-0 plan with its own guidance;
``hold_floor`` walks the last valid plan where it was put on the floor when a frame has no
valid candidate; ``tracker="odometry"`` gives the planner the waypoints and the goal projected
from the robot's pose instead of LK's tracks; the follower's ``goal_turn`` turns the robot
toward a goal that has left the image.

Any world runs it (:mod:`mjx_env.world`): the kinematic base (an ``EnvConfig``) or the trained
Go1 walking in MJX (an :class:`mjx_env.legged.World`), through the same reset / step / observe.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import flax.struct
import jax
import jax.numpy as jnp

from dippest_jax.diffusion.guidance import GuidanceConfig
from dippest_jax.diffusion.schedulers import NoiseSchedule
from dippest_jax.model import ModelConfig
from dippest_jax.planning import dippest
from dippest_jax.planning.dippest import DiPPeSTConfig, DiPPeSTState
from dippest_jax.sim.margin import inflate
from mjx_env.camera import cam_to_world, deproject, project, world_to_cam
from mjx_env.follower import FollowerConfig, follow
from mjx_env.kinematic import check_chunk, chunked_vmap
from mjx_env.world import State as EnvState
from mjx_env.world import camera_pose, env_config, observe, step

TRACKERS = ("lk", "odometry")


@dataclass(frozen=True)
class PlannedConfig:
    planner: DiPPeSTConfig  # its frame_hw must be the camera's (height, width)
    n_frames: int = 10  # planning frames a rollout runs
    steps_per_frame: int = 5  # control steps walked on each frame's plan
    follower: FollowerConfig = field(default_factory=FollowerConfig)
    # the first frame's global plan with another network than the local plans'
    # (``planner.model``): its config here, its weights the rollout's ``global_params``
    global_model: ModelConfig | None = None
    # that network's noise schedule (None: the local planner's, ``planner.schedule``)
    global_schedule: NoiseSchedule | None = None
    # m by which every obstacle in the camera image is widened before the planner sees it
    # (dippest_jax.sim.margin.inflate, from the depth image; an extension); 0 = off, the paper
    margin: float = 0.0
    # the first frame's global plan with this guidance instead of the local plans'
    # (``planner.guidance``); None: the same as theirs. An extension: e.g. the checkpoint's
    # recorded guidance for the one global plan and the paper's unguided sampler every frame
    global_guidance: GuidanceConfig | None = None
    # on a frame with no valid candidate, walk the last valid plan's floor points where they
    # were deprojected (the robot's odometry keeps a plan in place; at first the global plan's)
    # instead of the planner's fallback path deprojected anew; needs ``planner.fallback`` "keep"
    hold_floor: bool = False
    # how each frame finds the waypoints and the goal in the new image: "lk" (pyramidal LK,
    # eq. 2, as the paper) or "odometry" (an extension: the waypoints' floor points, put on the
    # floor with the depth image when they were planned, and the goal projected into the
    # camera from the robot's pose; LK needs texture, and the rendered floor has none)
    tracker: str = "lk"

    def __post_init__(self):
        for name in ("n_frames", "steps_per_frame"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected an int >= 1, got {v!r}")
        m = self.margin
        if isinstance(m, bool) or not isinstance(m, int | float) or not 0 <= m < 10:
            raise ValueError(f"margin: expected a distance in m in [0, 10), got {m!r}")
        if self.tracker not in TRACKERS:
            raise ValueError(f"tracker: expected one of {TRACKERS}, got {self.tracker!r}")
        g = self.global_guidance
        if g is not None and not isinstance(g, GuidanceConfig):
            raise ValueError(f"global_guidance: expected a GuidanceConfig or None, got {g!r}")
        if not isinstance(self.hold_floor, bool):
            raise ValueError(f"hold_floor: expected a bool, got {self.hold_floor!r}")
        if self.hold_floor and self.planner.fallback != "keep":
            raise ValueError(
                "hold_floor: walks the last valid plan on a frame with no valid candidate, so "
                f"planner.fallback must be 'keep', got {self.planner.fallback!r}"
            )
        if self.global_model is not None and not isinstance(self.global_model, ModelConfig):
            raise ValueError(
                f"global_model: expected a ModelConfig or None, got {type(self.global_model)}"
            )


@flax.struct.dataclass
class PlannedState:
    env: EnvState
    planner: DiPPeSTState
    held_xy: jax.Array  # [t_max, 2] the last valid plan's floor points (world; hold_floor)
    held_ok: jax.Array  # [t_max] their walkable flags
    wp_xy: jax.Array  # [n_waypoints, 2] the waypoints' floor points (tracker "odometry")
    wp_ok: jax.Array  # [n_waypoints] whether each has one (its depth was valid)


@flax.struct.dataclass
class FrameLog:
    """What each frame planned (stacked over frames by the rollout)."""

    pose: jax.Array  # [3] the robot's pose when it planned
    time: jax.Array  # the world's time then (s)
    path_px: jax.Array  # [t_max, 2] the local path in frame pixels
    path_xy: jax.Array  # [t_max, 2] the same on the floor (world)
    path_ok: jax.Array  # [t_max]
    valid: jax.Array  # the planner's validity check
    n_replans: jax.Array
    horizon: jax.Array
    n_kept: jax.Array  # the tracked waypoints still kept after this frame's tracking
    goal_px: jax.Array  # [2] the goal's pixel as this frame's tracking put it


def check_configs(world, pcfg: PlannedConfig) -> None:
    env_cfg = env_config(world)
    cam = (env_cfg.camera.height, env_cfg.camera.width)
    if tuple(pcfg.planner.frame_hw) != cam:
        raise ValueError(
            f"planner.frame_hw: expected the head camera's (height, width) {cam}, "
            f"got {tuple(pcfg.planner.frame_hw)}"
        )


def goal_pixel(world, env: EnvState) -> jax.Array:
    """The global goal (on the floor) in the head camera's frame pixels [2] (u, v), clamped into
    the frame; behind the camera: the top corner on the goal's side."""
    env_cfg = env_config(world)
    w, h = env_cfg.camera.width, env_cfg.camera.height
    g = jnp.array([env.scene.goal[0], env.scene.goal[1], 0.0])
    p = world_to_cam(camera_pose(world, env), g)
    front = p[2] > 1e-3
    uv, _ = project(env_cfg.camera, jnp.where(front, p, jnp.array([0.0, 0.0, 1.0])))
    side = jnp.where(p[0] >= 0, w - 1.0, 0.0)  # camera x points right
    uv = jnp.where(front, uv, jnp.stack([side, 0.0]))
    return jnp.clip(uv, 0.0, jnp.array([w - 1.0, h - 1.0]))


def floor_path(world, env: EnvState, path_px, depth):
    """Frame pixels [T, 2] (u, v) and the depth image [H, W] -> (world floor points [T, 2],
    valid [T]): each pixel deprojected with its depth (eq. 8), nearest pixel."""
    h, w = depth.shape
    col = jnp.clip(jnp.round(path_px[:, 0]).astype(jnp.int32), 0, w - 1)
    row = jnp.clip(jnp.round(path_px[:, 1]).astype(jnp.int32), 0, h - 1)
    d = depth[row, col]
    ok = jnp.isfinite(d) & (d > 0)
    p_cam = deproject(env_config(world).camera, path_px, jnp.where(ok, d, 1.0))
    xy = cam_to_world(camera_pose(world, env), p_cam)[:, :2]
    return jnp.where(ok[:, None], xy, env.pose[:2]), ok


def global_planner(pcfg: PlannedConfig) -> DiPPeSTConfig:
    """The planner config of the first frame's global plan: ``pcfg.planner`` with
    ``pcfg.global_model`` as its network and ``pcfg.global_guidance`` as its guidance when
    they are set."""
    d = pcfg.planner
    if pcfg.global_guidance is not None:
        d = dataclasses.replace(d, guidance=pcfg.global_guidance)
    if pcfg.global_model is None:
        return d
    sched = pcfg.global_schedule or d.schedule
    return dataclasses.replace(d, model=pcfg.global_model, schedule=sched)


def batch_configs(pcfg: PlannedConfig, n_envs: int) -> tuple[PlannedConfig, PlannedConfig]:
    """(the first frame's config, every later frame's) for ``n_envs`` environments planning at
    once: ``pcfg`` with the planners' ``exec`` "auto" choices resolved for that batch
    (:func:`dippest_jax.planning.dippest.for_batch`); the first's planner carries the global
    network (``global_model`` folded in)."""
    d = pcfg.planner
    g = dippest.for_batch(global_planner(pcfg), n_envs, d.global_horizon)
    # g has the global network and guidance folded in
    c_init = dataclasses.replace(pcfg, planner=g, global_model=None, global_guidance=None)
    c_step = dataclasses.replace(pcfg, planner=dippest.for_batch(d, n_envs, d.horizon_buckets))
    return c_init, c_step


def planner_view(world, pcfg: PlannedConfig, env: EnvState):
    """The head camera's (rgb, depth) as the planner sees them: with ``pcfg.margin`` every
    obstacle in rgb widened by that many metres (:func:`dippest_jax.sim.margin.inflate`)."""
    rgb, depth = observe(world, env)
    if pcfg.margin > 0:
        cam = env_config(world).camera
        rgb, _ = inflate(cam, camera_pose(world, env), rgb, depth, float(pcfg.margin))
    return rgb, depth


def walkable(dcfg: DiPPeSTConfig, ok, valid):
    """The plan's points the follower may walk: ``ok`` [..., T] (their depth is valid), none of
    them where the frame had no valid candidate (``valid`` [...]) and ``dcfg.fallback`` is
    "stop" (the follower's safe stop: the robot stands; the planner's stop path, the
    bottom-centre pixel, lies on the floor ahead of it and would be walked)."""
    if dcfg.fallback != "stop":
        return ok
    return ok & jnp.asarray(valid)[..., None]


def hold(pcfg: PlannedConfig, xy, ok, valid, held_xy, held_ok):
    """(xy, ok, held_xy, held_ok): the floor path a frame walks and the one held for the next
    frames. With ``pcfg.hold_floor`` a frame with no valid candidate (``valid`` False) walks the
    held path (the last valid plan's floor points, where they were deprojected) and a valid one
    replaces it; otherwise the frame's own path, the held one unchanged. Any leading batch
    shape (``valid`` [...], paths [..., T, 2])."""
    if not pcfg.hold_floor:
        return xy, ok, held_xy, held_ok
    v = jnp.asarray(valid)
    xy = jnp.where(v[..., None, None], xy, held_xy)
    ok = jnp.where(v[..., None], ok, held_ok)
    return xy, ok, xy, ok


def start(world, pcfg: PlannedConfig, params, env: EnvState, key) -> PlannedState:
    """One environment's first frame: the global plan from the head camera toward the goal
    (``params`` are ``pcfg.global_model``'s weights when it is set), deprojected onto the floor
    as the held path (:func:`hold`)."""
    dcfg = global_planner(pcfg)
    rgb, depth = planner_view(world, pcfg, env)
    ps = dippest.init(dcfg, params, rgb, dcfg.current, goal_pixel(world, env), key)
    xy, ok = floor_path(world, env, ps.global_path, depth)
    wp_xy, wp_ok = floor_path(world, env, ps.waypoints, depth)
    return PlannedState(env=env, planner=ps, held_xy=xy, held_ok=ok, wp_xy=wp_xy, wp_ok=wp_ok)


def odometry_tracks(world, env: EnvState, wp_xy, wp_ok):
    """The waypoints' floor points ``wp_xy`` [N, 2] (world) and the global goal projected into
    the head camera at the robot's pose -> (points [N + 1, 2] frame pixels, ok [N + 1]), the
    form of ``dippest.step``'s ``tracked``: a waypoint is ok when it has a floor point
    (``wp_ok``), lies in front of the camera and inside the frame; the goal always is
    (:func:`goal_pixel`, clamped into the frame)."""
    cam = env_config(world).camera
    pts = jnp.concatenate([wp_xy, jnp.zeros_like(wp_xy[:, :1])], -1)
    p = world_to_cam(camera_pose(world, env), pts)
    front = p[:, 2] > 1e-2
    uv, _ = project(cam, jnp.where(front[:, None], p, jnp.array([0.0, 0.0, 1.0])))
    inside = (
        (uv[:, 0] >= 0)
        & (uv[:, 0] <= cam.width - 1)
        & (uv[:, 1] >= 0)
        & (uv[:, 1] <= cam.height - 1)
    )
    ok = wp_ok & front & inside
    q = jnp.concatenate([jnp.where(ok[:, None], uv, 0.0), goal_pixel(world, env)[None]])
    return q, jnp.concatenate([ok, jnp.ones(1, bool)])


def tracks(world, pcfg: PlannedConfig, env: EnvState, s: PlannedState):
    """``dippest.step``'s ``tracked`` for ``pcfg.tracker``: None for "lk" (the planner tracks),
    :func:`odometry_tracks` for "odometry"."""
    if pcfg.tracker == "lk":
        return None
    return odometry_tracks(world, env, s.wp_xy, s.wp_ok)


def frame(world, pcfg: PlannedConfig, params, s: PlannedState):
    """One environment's frame: plan on the head camera's image, then walk the plan for
    ``steps_per_frame`` control steps -> (state, FrameLog)."""
    rgb, depth = planner_view(world, pcfg, s.env)
    ps, plan = dippest.step(pcfg.planner, params, s.planner, rgb, tracks(world, pcfg, s.env, s))
    xy, ok = floor_path(world, s.env, plan.path, depth)
    ok = walkable(pcfg.planner, ok, plan.valid)
    xy, ok, held_xy, held_ok = hold(pcfg, xy, ok, plan.valid, s.held_xy, s.held_ok)

    def walk(env, _):
        twist = follow(pcfg.follower, xy, ok, env.pose[:2], env.pose[2], env.scene.goal)
        return step(world, env, twist), None

    env, _ = jax.lax.scan(walk, s.env, None, length=pcfg.steps_per_frame)
    log = FrameLog(
        pose=s.env.pose,
        time=s.env.time,
        path_px=plan.path,
        path_xy=xy,
        path_ok=ok,
        valid=plan.valid,
        n_replans=plan.n_replans,
        horizon=plan.horizon,
        n_kept=jnp.sum(ps.kept),
        goal_px=ps.goal,
    )
    return s.replace(env=env, planner=ps, held_xy=held_xy, held_ok=held_ok), log


def make_planned_rollout(world, pcfg: PlannedConfig, mesh=None, env_chunk: int | None = 1024):
    """rollout_fn(params, envs [E] (``mjx_env.world.reset(world, ...)`` vmapped), keys [E],
    global_params=None) -> (final PlannedState [E], FrameLog [E, n_frames]) for ``world``, an
    ``EnvConfig`` (kinematic) or an ``mjx_env.legged.World``: every environment plans from its own
    camera and walks its own plan, ``pcfg.n_frames`` frames, in one jitted call.
    ``global_params``: the weights of ``pcfg.global_model`` (given if and only if it is set),
    which plans the first frame's global path; ``params`` plan the local paths.

    The planner's ``exec`` "auto" choices are resolved for the whole batch
    when the function is traced (:func:`dippest_jax.planning.dippest.for_batch`), as
    ``dippest.make_batched`` does. ``mesh`` (a :func:`dippest_jax.parallel.env_mesh`): the
    environments (a multiple of its devices) are split over its devices, the weights
    replicated; each GPU runs the same code on its slice (and resolves "auto" for it).
    ``env_chunk``: at most this many environments (on each device) plan and walk at once; a
    larger batch runs chunk after chunk (``lax.map``; "auto" is resolved for the chunk), with
    the same results. None: all at once."""
    check_configs(world, pcfg)
    check_chunk(env_chunk, "env_chunk")

    def rollout(params, envs: EnvState, keys, global_params):
        n = keys.shape[0] if env_chunk is None else min(keys.shape[0], env_chunk)
        c_init, c_step = batch_configs(pcfg, n)
        g_params = params if global_params is None else global_params

        def one(env, key):
            s = start(world, c_init, g_params, env, key)
            body = lambda s, _: frame(world, c_step, params, s)
            return jax.lax.scan(body, s, None, length=pcfg.n_frames)

        return chunked_vmap(lambda a: one(*a), env_chunk, "env_chunk")((envs, keys))

    if mesh is None:
        body = rollout
    else:
        from dippest_jax.parallel import shard_envs

        body = shard_envs(rollout, mesh, (False, True, True, False))

    def checked(params, envs: EnvState, keys, global_params=None):
        if (global_params is None) != (pcfg.global_model is None):
            raise ValueError(
                "global_params: expected the weights of PlannedConfig.global_model if and only "
                f"if it is set (global_model is {'None' if pcfg.global_model is None else 'set'})"
            )
        return body(params, envs, keys, global_params)

    return jax.jit(checked)


def episode_states(final: PlannedState, log: FrameLog, env: int = 0):
    """One environment of a rollout as a list of world states (one per frame, then the final
    one) with each frame's floor path and its valid points, for ``mjx_env.video.write_episode``.
    -> (states, paths [F + 1, T, 2], oks [F + 1, T])."""
    pick = lambda tree: jax.tree.map(lambda a: a[env], tree)
    last, lg = pick(final.env), pick(log)
    n = lg.pose.shape[0]
    states = [last.replace(pose=lg.pose[i], time=lg.time[i]) for i in range(n)] + [last]
    paths = jnp.concatenate([lg.path_xy, lg.path_xy[-1:]])
    oks = jnp.concatenate([lg.path_ok, lg.path_ok[-1:]])
    return states, paths, oks


__all__ = [
    "FrameLog",
    "batch_configs",
    "PlannedConfig",
    "PlannedState",
    "episode_states",
    "floor_path",
    "frame",
    "goal_pixel",
    "hold",
    "make_planned_rollout",
    "odometry_tracks",
    "planner_view",
    "start",
    "tracks",
    "walkable",
]
