"""``dippest local``: DiPPeST on recorded frames, written as an overlay video."""

from __future__ import annotations

from dippest_jax.cli._args import (
    GLOBAL_CHECKPOINT_HELP,
    GUIDANCE_HELP,
    LOCAL_CHECKPOINT_HELP,
    nonneg_float,
    point,
)


def run(args) -> int:
    import jax

    from dippest_jax.planning.dippest import DiPPeSTConfig, frame_guidance
    from dippest_jax.planning.footage import load_frames, run_on_frames
    from dippest_jax.planning.planner import load_dippest_planners

    frames = load_frames(args.frames, args.max_frames)
    planner, glob = load_dippest_planners(args.checkpoint, args.global_checkpoint)
    buckets = planner.horizon_buckets or (64, 128, 192, 256)
    h, w = frames.shape[1:3]
    cfg = DiPPeSTConfig(
        model=planner.cfg,
        schedule=planner.schedule,
        horizon_buckets=tuple(buckets),
        global_horizon=max(buckets),
        steps=args.steps,
        frame_hw=(h, w),
        current_px=tuple(args.start),
        guidance=frame_guidance(planner.guidance, args.guidance),
    )
    last = [0.0]

    def progress(i, n):
        if i == n or i - last[0] >= max(1, n // 10):
            last[0] = i
            print(f"frame {i}/{n}", flush=True)

    log = run_on_frames(
        cfg,
        planner.params,
        frames,
        args.start,
        args.goal,
        jax.random.key(args.seed),
        args.out,
        progress=progress,
        global_model=None if glob is None else (glob.cfg, glob.params, glob.schedule),
    )
    ok = sum(r["valid"] for r in log)
    print(f"{len(log)} local plans, {ok} valid -> {args.out}")
    return 0


def add_parser(sub) -> None:
    lo = sub.add_parser("local", help="run DiPPeST on recorded frames and write an overlay video")
    lo.add_argument("frames", help="a video file or a folder of images (all the same size)")
    lo.add_argument("--start", type=point, required=True, help="robot pixel 'x,y' in the frame")
    lo.add_argument("--goal", type=point, required=True, help="goal pixel 'x,y' in frame 0")
    lo.add_argument("--out", default="out/local.mp4", help="overlay MP4 (default out/local.mp4)")
    lo.add_argument("--checkpoint", help=LOCAL_CHECKPOINT_HELP)
    lo.add_argument("--global-checkpoint", help=GLOBAL_CHECKPOINT_HELP)
    lo.add_argument("--steps", type=int, default=10, help="DDIM steps (default 10)")
    lo.add_argument("--max-frames", type=int, help="use only the first N frames")
    lo.add_argument("--guidance", type=nonneg_float, default=0.0, help=GUIDANCE_HELP)
    lo.add_argument("--seed", type=int, default=0)
    lo.set_defaults(func=run)
