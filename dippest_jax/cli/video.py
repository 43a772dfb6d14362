"""``dippest video``: an episode of the simulated Go1, chase view beside the head camera."""

from __future__ import annotations

import sys
from pathlib import Path

from dippest_jax.cli._args import GLOBAL_CHECKPOINT_HELP, LOCAL_CHECKPOINT_HELP


def _write_sheet(path, frames, n: int = 4) -> None:
    """``--sheet``: ``n`` frames of the episode, evenly spaced, one above the other, as a PNG."""
    if not path:
        return
    from dippest_jax.io.viz import frame_sheet, save_png

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_png(path, frame_sheet(frames, n))


def _planned_video(args, cfg, policy=None) -> int:
    """``dippest video --planner dippest``: one robot plans with DiPPeST from its head camera
    every frame and walks the plan (``dippest_jax.sim.planned``); each frame draws its own plan.
    With ``policy`` the Go1 walks in MJX (``mjx_env.legged``), else the kinematic base moves."""
    from functools import partial

    import jax

    from dippest_jax.planning.dippest import DiPPeSTConfig
    from dippest_jax.planning.planner import load_dippest_planners
    from dippest_jax.sim.planned import PlannedConfig, episode_states, make_planned_rollout
    from mjx_env import world as W
    from mjx_env.video import write_episode

    if args.seconds <= 0 or args.fps <= 0:
        print(f"dippest video: --seconds, --fps: expected > 0, got {args.seconds}, {args.fps}",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        planner, glob = load_dippest_planners(args.checkpoint, args.global_checkpoint)
    except (FileNotFoundError, ValueError) as e:
        print(f"dippest video: --checkpoint, --global-checkpoint: {e}", file=sys.stderr)
        return 2
    hw = (cfg.camera.height, cfg.camera.width)
    dcfg = DiPPeSTConfig(model=planner.cfg, frame_hw=hw, schedule=planner.schedule)
    sub = max(1, int(round(1.0 / (args.fps * cfg.dt))))
    pcfg = PlannedConfig(
        planner=dcfg,
        n_frames=int(args.seconds * args.fps),
        steps_per_frame=sub,
        global_model=None if glob is None else glob.cfg,
        global_schedule=None if glob is None else glob.schedule,
    )
    if policy is None:
        world = cfg
    else:
        from mjx_env.legged import make_world

        world = make_world(cfg, policy)
    k_env, k_plan = jax.random.split(jax.random.key(args.seed))
    envs = jax.vmap(partial(W.reset, world))(k_env[None])
    rollout = make_planned_rollout(world, pcfg)
    final, log = rollout(planner.params, envs, k_plan[None], None if glob is None else glob.params)
    states, paths, oks = episode_states(final, log)
    frames = write_episode(cfg, states, args.out, path_xy=paths, path_ok=oks, fps=args.fps)
    _write_sheet(args.sheet, frames)
    last = states[-1]
    n_valid = int(log.valid.sum())
    print(
        f"{len(states)} frames -> {args.out}; reached={bool(last.reached)} "
        f"collided={bool(last.collided)} path {float(last.path_length):.2f} m; "
        f"valid local plans {n_valid} / {pcfg.n_frames}"
    )
    return 0


def run(args) -> int:
    import jax

    from mjx_env.registry import make_env
    from mjx_env.video import straight_line_episode, write_episode

    try:
        w, h = (int(v) for v in args.res.lower().split("x"))
    except ValueError:
        print(f"dippest video: --res: expected WxH like 96x72, got {args.res!r}", file=sys.stderr)
        return 2
    try:
        cfg = make_env(args.env, view=args.view, resolution=(w, h))
    except ValueError as e:
        print(f"dippest video: {e}", file=sys.stderr)
        return 2
    policy = None
    if args.env.startswith("policy_"):
        try:
            from mjx_env.legged import load_policy
        except ImportError as e:
            print(
                f'dippest video: the policy mode needs brax (pip install -e ".[policy]"): {e}',
                file=sys.stderr,
            )
            return 2
        try:
            policy, _ = load_policy(args.policy)
        except FileNotFoundError as e:
            print(f"dippest video: --policy: {e}", file=sys.stderr)
            return 2
    if args.planner == "dippest":
        return _planned_video(args, cfg, policy)
    try:
        states, path = straight_line_episode(
            cfg, jax.random.key(args.seed), args.seconds, args.fps, policy=policy
        )
    except ValueError as e:
        print(f"dippest video: {e}", file=sys.stderr)
        return 2
    frames = write_episode(cfg, states, args.out, path_xy=path, fps=args.fps)
    _write_sheet(args.sheet, frames)
    last = states[-1]
    print(
        f"{len(states)} frames -> {args.out}; reached={bool(last.reached)} "
        f"collided={bool(last.collided)} path {float(last.path_length):.2f} m"
    )
    return 0


def add_parser(sub) -> None:
    vi = sub.add_parser(
        "video",
        help="render an episode (chase view beside the head camera) to MP4",
        description="The follower tracks the straight start-goal line (--planner line, a "
        "visual check of the world, the camera and the follower) or DiPPeST's local plans, made "
        "every frame from the robot's camera with the shipped checkpoint (--planner dippest, "
        "any world). Third-person chase view on the left, the robot's camera on the "
        "right, the path in green. kinematic_* worlds move the base exactly; policy_* worlds "
        "walk the trained Go1 policy in MJX (needs brax).",
    )
    vi.add_argument(
        "--planner",
        default="line",
        choices=("line", "dippest"),
        help="line: the straight start-goal line; dippest: plan every frame from the head camera",
    )
    vi.add_argument("--checkpoint", help="--planner dippest: " + LOCAL_CHECKPOINT_HELP)
    vi.add_argument(
        "--global-checkpoint",
        help="--planner dippest: " + GLOBAL_CHECKPOINT_HELP,
    )
    vi.add_argument("--env", default="kinematic_static_medium", help="a name in ENV_NAMES")
    vi.add_argument(
        "--view", default="robot_eye", help="camera view: robot_eye, human_eye or top_down"
    )
    vi.add_argument("--res", default="96x72", help="camera WxH (default 96x72)")
    vi.add_argument(
        "--policy", help="policy folder for policy_* worlds (default: checkpoints/go1_policy)"
    )
    vi.add_argument("--seconds", type=float, default=8.0)
    vi.add_argument("--fps", type=int, default=10)
    vi.add_argument("--seed", type=int, default=0)
    vi.add_argument("--out", default="out/episode.mp4", help="MP4 (default out/episode.mp4)")
    vi.add_argument("--sheet", help="also write 4 evenly spaced frames, stacked, to this PNG")
    vi.set_defaults(func=run)
