"""``dippest eval-sim``: the paper's Table I and Sec. V-A ablations in simulation, many robots at
once (``dippest_jax.sim.evaluate``)."""

from __future__ import annotations

import argparse
import sys

from dippest_jax.cli._args import (
    FRAME_GUIDANCE_HELP,
    GLOBAL_CHECKPOINT_HELP,
    LOCAL_CHECKPOINT_HELP,
    frame_guidance_spec,
)


def _names(text: str) -> tuple[str, ...]:
    if text.strip().lower() in ("", "none"):
        return ()
    return tuple(v.strip() for v in text.split(",") if v.strip())


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected WxH like 100x100, got {text!r}") from e
    return w, h


def _sizes(text: str) -> tuple[tuple[int, int], ...]:
    return tuple(_size(v) for v in _names(text))


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in _names(text))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected integers like 64,128, got {text!r}") from e


def _rel(path: str) -> str:
    """A path inside the repository relative to it (as results record checkpoints)."""
    from pathlib import Path

    from dippest_jax.planning.planner import REPO_ROOT

    p = Path(path).resolve()
    return str(p.relative_to(REPO_ROOT)) if p.is_relative_to(REPO_ROOT) else str(p)


def run(args) -> int:
    from dippest_jax.planning.planner import load_dippest_planners
    from dippest_jax.sim.dwa import DWAConfig
    from dippest_jax.sim.evaluate import OracleConfig, PlannerKnobs, SimEvalConfig, run_sim_eval

    knobs = PlannerKnobs(
        scheduler=args.scheduler,
        steps=args.steps,
        replans=args.replans,
        horizon_buckets=args.buckets or None,
        n_waypoints=args.waypoints,
        lk_window=args.lk_window,
        lk_levels=args.lk_levels,
        warm_steps=args.warm_steps,
        fallback=args.fallback,
        check_region=args.check_region,
        tracker=args.tracker,
        goal_turn=args.goal_turn,
        guidance=args.guidance,
        global_guidance=args.global_guidance,
    )
    cfg = SimEvalConfig(
        world=args.world,
        episodes=args.episodes,
        ablation_episodes=args.ablation_episodes or args.episodes // 4 or 1,
        chunk=args.chunk,
        methods=args.methods,
        settings=args.settings,
        ablations=args.ablations,
        ablation_setting=args.ablation_setting,
        views=args.views,
        sizes=args.sizes,
        resolution=args.res,
        blockers=args.blockers,
        blocker_height=args.blocker_height,
        margin=args.margin,
        seconds=args.seconds,
        plan_hz=args.plan_hz,
        seed=args.seed,
        videos=args.videos,
        planner=knobs,
        oracle=OracleConfig(cell=args.oracle_cell),
        dwa=DWAConfig(memory=args.dwa_memory),
    )
    try:
        planner, glob = load_dippest_planners(args.checkpoint, args.global_checkpoint)
    except (FileNotFoundError, ValueError) as e:
        print(f"dippest eval-sim: --checkpoint: {e}", file=sys.stderr)
        return 2
    if args.local_size:
        try:  # the local frames at another size; the frame-0 global plan at the checkpoint's
            glob, planner = glob or planner, planner.at_size(args.local_size)
        except ValueError as e:
            print(f"dippest eval-sim: --local-size: {e}", file=sys.stderr)
            return 2
    policy, policy_src = None, None
    if cfg.world == "legged":
        try:
            from mjx_env.legged import DEFAULT_POLICY, load_policy
        except ImportError as e:
            print(
                f'dippest eval-sim: the legged world needs brax (pip install -e ".[policy]"): {e}',
                file=sys.stderr,
            )
            return 2
        try:
            policy, _ = load_policy(args.policy)
        except FileNotFoundError as e:
            print(f"dippest eval-sim: --policy: {e}", file=sys.stderr)
            return 2
        policy_src = str(args.policy or DEFAULT_POLICY)
    sources = {
        "checkpoint": _rel(planner.source),
        "global_checkpoint": None if glob is None else _rel(glob.source),
        "policy": None if policy_src is None else _rel(policy_src),
    }
    if args.local_size:
        sources["local_size"] = args.local_size
    cells = cfg.cells()
    print(
        f"dippest eval-sim: {len(cells)} cells, {sum(cells.values())} episodes of "
        f"{cfg.seconds:g} s ({cfg.world} world) -> {args.out}",
        flush=True,
    )
    res = run_sim_eval(
        cfg,
        planner,
        args.out,
        policy=policy,
        global_planner=glob,
        sources=sources,
        progress=lambda m: print(m, flush=True),
        stop_after=args.stop_after,
        report_only=args.report_only,
    )
    if res is None:
        return 0
    from dippest_jax.sim.evaluate import markdown

    text = markdown(res)
    print(text.split("\n## Every cell")[0].rstrip())
    print(f"\nwrote {args.out}/table.md, results.json, plots and videos")
    return 0


def add_parser(sub) -> None:
    from dippest_jax.sim.names import ABLATIONS, METHODS, SETTINGS, VIEWS

    p = sub.add_parser(
        "eval-sim",
        help="closed-loop evaluation in simulation: Table I and the ablations (many robots)",
        description="Many simulated Go1 robots plan from their head cameras and walk their plans "
        "at once; each method runs on the same scenes with the same seeds. Methods: dippest "
        "(global plan on frame 0, DiPPeST's local plan every frame), dipper_only (the frame-0 "
        "global plan followed open loop), line (the straight start-goal line), oracle (the exact "
        "shortest path on the true top-down occupancy), dwa (the dynamic window approach on the "
        "depth image, a classical local planner). Prints Table I (collision avoidance, "
        "goal reaching and their mean, 95 % intervals) and writes OUT/table.md, results.json, "
        "the ablation plots (roi_variance.png, view.png, size.png) and videos/. Every finished "
        "chunk of episodes is kept in OUT/chunks: run the same command again to resume.",
    )
    p.add_argument(
        "--world",
        default="kinematic",
        choices=("kinematic", "legged"),
        help="kinematic: the base moves exactly as commanded; legged: the trained Go1 "
        "policy walks in MJX (needs brax)",
    )
    p.add_argument("--episodes", type=int, default=1024, help="episodes per Table I cell (1024)")
    p.add_argument(
        "--ablation-episodes",
        type=int,
        default=0,
        help="episodes per ablation cell (default: a quarter of --episodes)",
    )
    p.add_argument(
        "--chunk",
        type=int,
        default=256,
        help="episodes run at once at 100x100 (larger images: fewer; default 256)",
    )
    p.add_argument(
        "--methods",
        type=_names,
        default=METHODS,
        help=f"comma-separated, from {','.join(METHODS)} (default: all)",
    )
    p.add_argument(
        "--settings",
        type=_names,
        default=SETTINGS,
        help="scene presets of Table I, comma-separated (default: all six)",
    )
    p.add_argument(
        "--ablations",
        type=_names,
        default=ABLATIONS,
        help=f"from {','.join(ABLATIONS)}, or none (default: all)",
    )
    p.add_argument(
        "--ablation-setting",
        default="static_medium",
        help="the scene preset of the ablations (default static_medium)",
    )
    p.add_argument(
        "--views",
        type=_names,
        default=VIEWS,
        help="camera views of the view ablation",
    )
    p.add_argument(
        "--sizes",
        type=_sizes,
        default=((100, 100), (640, 480), (1280, 720)),
        help="renders of the image-size ablation, WxH comma-separated",
    )
    p.add_argument(
        "--blockers",
        type=int,
        default=1,
        help="static obstacles put on each scene's start-goal segment, so the straight line is "
        "blocked (default 1; 0: the presets as they are, which keep a passage along it)",
    )
    p.add_argument(
        "--blocker-height",
        type=float,
        default=0.0,
        help="0 (default): blockers 0.6-1.0 m tall, which hide the goal from the head camera; "
        "> 0: boxes this many m tall (0.1 keeps the goal in view, as DiPPeST assumes)",
    )
    p.add_argument(
        "--margin",
        type=float,
        default=0.0,
        help="m by which DiPPeST's and DiPPeR's camera images widen every obstacle, from the "
        "depth image (an extension; e.g. 0.25, the robot's radius; default 0: the paper's)",
    )
    p.add_argument("--res", type=_size, default=(100, 100), help="Table I's head camera WxH")
    p.add_argument("--seconds", type=float, default=30.0, help="simulated s an episode may take")
    p.add_argument("--plan-hz", type=float, default=5.0, help="planning frames a simulated s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--videos",
        type=int,
        default=2,
        help="episodes of each Table I cell (method and setting) written as MP4 (2)",
    )
    p.add_argument("--checkpoint", help=LOCAL_CHECKPOINT_HELP)
    p.add_argument("--global-checkpoint", help=GLOBAL_CHECKPOINT_HELP)
    p.add_argument("--policy", help="Go1 policy folder (default: checkpoints/go1_policy)")
    p.add_argument("--scheduler", default="ddim", choices=("ddim", "ddpm", "dpm++2m"))
    p.add_argument("--steps", type=int, default=10, help="denoising steps a plan (10)")
    p.add_argument("--replans", type=int, default=3, help="R: candidates a frame = R + 1 (3)")
    p.add_argument(
        "--buckets",
        type=_ints,
        default=(),
        help="horizon buckets, e.g. 64,128 (default: the checkpoint's)",
    )
    p.add_argument(
        "--fallback",
        choices=("keep", "stop", "floor"),
        default="keep",
        help="what DiPPeST walks when no candidate of a frame is valid: 'keep' (default; the "
        "previous valid plan, moved with the image), 'stop' (stand and plan again) or 'floor' "
        "(an extension: the last valid plan where it was put on the floor, at first the "
        "global plan)",
    )
    p.add_argument(
        "--check-region",
        choices=("roi", "frame"),
        default="roi",
        help="where DiPPeST's local candidates must keep to the local goal's intensities: "
        "'roi' (default; inside the ROI box too) or 'frame' (anywhere; a detour may leave "
        "the ROI)",
    )
    p.add_argument(
        "--tracker",
        choices=("lk", "odometry"),
        default="lk",
        help="how each frame finds DiPPeST's waypoints and goal: 'lk' (default; pyramidal LK "
        "on the image, as the paper) or 'odometry' (an extension: their floor points "
        "projected from the robot's pose; LK needs texture, the rendered floor has none)",
    )
    p.add_argument(
        "--goal-turn",
        type=float,
        help="an extension: DiPPeST's robot turns in place toward the goal when the goal's "
        "bearing exceeds this many rad (e.g. 0.75, a little beyond the 0.61 rad from the "
        "head camera's axis to its image's edge), so the goal comes back into the image it "
        "plans on (default: off)",
    )
    p.add_argument(
        "--warm-steps",
        type=int,
        help="warm-started replanning: each frame denoises this many steps from the previous "
        "plan (default: from pure noise, as the paper)",
    )
    p.add_argument("--guidance", type=frame_guidance_spec, default="none", help=FRAME_GUIDANCE_HELP)
    p.add_argument(
        "--global-guidance",
        type=frame_guidance_spec,
        help="guidance of the frame-0 global plan (DiPPeST's and DiPPeR only's), in the forms "
        "of --guidance (default: the same as --guidance)",
    )
    p.add_argument(
        "--local-size",
        type=int,
        help="DiPPeST's local frames with the checkpoint's network on images of this side, px "
        "(a map-reading network only; Planner.at_size: the same weights, the wavefront's sweeps "
        "scaled with the side; e.g. 50 for dipper_wave, the size it was trained at); the "
        "frame-0 global plan keeps the checkpoint's size (or --global-checkpoint's)",
    )
    p.add_argument("--waypoints", type=int, default=16, help="tracked waypoints (16)")
    p.add_argument("--lk-window", type=int, help="LK window (default: LKConfig's)")
    p.add_argument("--lk-levels", type=int, help="LK pyramid levels (default: LKConfig's)")
    p.add_argument("--oracle-cell", type=float, default=0.1, help="oracle grid cell, m (0.1)")
    p.add_argument(
        "--dwa-memory",
        type=int,
        default=5,
        help="frames of depth points DWA keeps (5; 1 = the current frame only)",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="run nothing: write table.md and results.json from the chunks finished so far in "
        "--out (a run of the same arguments), marked partial",
    )
    p.add_argument("--stop-after", type=int, help=argparse.SUPPRESS)  # tests: stop mid-run
    p.add_argument("--out", default="out/eval_sim", help="output folder (default out/eval_sim)")
    p.set_defaults(func=run)
