"""``dippest`` command line: plan on a map image, run DiPPeST on footage, render an episode
video, convert, train."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ASSETS = Path(__file__).resolve().parent / "assets"
EXAMPLE_MAP = ASSETS / "example_map.png"


def _nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not v >= 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return v


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError as e:
        raise argparse.ArgumentTypeError(
            f"expected 'x,y' (x = column, y = row), got {text!r}"
        ) from e
    return x, y


def _cmd_plan(args) -> int:
    import jax
    import numpy as np

    from dippest_jax.planner import load_planner
    from dippest_jax.viz import ORANGE, RED, load_rgb, overlay_paths, save_png

    if args.image is None:
        image_path = EXAMPLE_MAP
        ex = json.loads(EXAMPLE_MAP.with_suffix(".json").read_text())
        start = tuple(args.start or ex["start"])
        goal = tuple(args.goal or ex["goal"])
    else:
        image_path = Path(args.image)
        if args.start is None or args.goal is None:
            print("error: --start and --goal are required with an IMAGE", file=sys.stderr)
            return 2
        start, goal = args.start, args.goal
    image = load_rgb(image_path)
    planner = load_planner(args.checkpoint)
    t0 = time.perf_counter()
    res = planner.plan(
        image[None],
        np.asarray([start], np.float32),
        np.asarray([goal], np.float32),
        jax.random.key(args.seed),
        scheduler=args.scheduler,
        steps=args.steps,
        num_samples=args.samples,
        horizon=args.horizon,
        inpaint=args.inpaint,
        guidance=args.guidance,
    )
    path = np.asarray(res.paths[0])
    valid = bool(res.valid[0])
    dt = time.perf_counter() - t0
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_png(out, overlay_paths(image, [path], start, goal, colors=[RED if valid else ORANGE]))
    record = {
        "image": str(image_path),
        "checkpoint": planner.source,
        "start": list(start),
        "goal": list(goal),
        "scheduler": args.scheduler,
        "steps": args.steps,
        "num_samples": args.samples,
        "guidance": args.guidance,
        "valid": valid,
        "length_px": float(res.length[0]),
        "path": path.round(3).tolist(),
    }
    if args.json:
        Path(args.json).write_text(json.dumps(record, indent=1) + "\n")
    print(
        f"{'valid' if valid else 'INVALID'} path, {len(path)} points, length "
        f"{record['length_px']:.1f} px, {args.scheduler}-{args.steps} x{args.samples} "
        f"({dt:.2f} s incl. compile) -> {out}"
    )
    return 0


def _cmd_convert(args) -> int:
    from dippest_jax import checkpoint
    from dippest_jax.convert import from_torch

    overrides = {}
    if args.image_size:
        overrides["image_size"] = tuple(int(v) for v in args.image_size.split(","))
    if args.n_groups:
        overrides["n_groups"] = args.n_groups
    cfg, params = from_torch(args.input, allow_pickle=args.allow_pickle, **overrides)
    checkpoint.save(
        args.output,
        cfg,
        params,
        weights_dtype="float16" if args.fp16 else "float32",
        metadata={"converted_from": str(args.input)},
    )
    parts = [p for p in ("encoder", "unet") if getattr(cfg, p) is not None]
    print(f"converted {args.input} ({' + '.join(parts)}) -> {args.output}")
    return 0


def _cmd_local(args) -> int:
    import jax

    from dippest_jax.guidance import GuidanceConfig
    from dippest_jax.local.dippest import DiPPeSTConfig
    from dippest_jax.local.footage import load_frames, run_on_frames
    from dippest_jax.planner import load_planner

    frames = load_frames(args.frames, args.max_frames)
    planner = load_planner(args.checkpoint)
    glob = load_planner(args.global_checkpoint) if args.global_checkpoint else None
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
        guidance=GuidanceConfig(scale=args.guidance),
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


def _cmd_train(args) -> int:
    from dippest_jax.training import TrainConfig, tiny_train_config, train

    t0 = time.perf_counter()
    if args.config == "tiny":
        tc = tiny_train_config()
    elif args.config:
        tc = TrainConfig.from_dict(json.loads(Path(args.config).read_text()))
    else:
        tc = TrainConfig()
    if args.steps:
        tc = dataclasses.replace(tc, steps=args.steps)
    if args.init_from:
        tc = dataclasses.replace(tc, init_from=args.init_from)
    problems = None
    if args.problems_cache:
        import numpy as np

        from dippest_jax.data import make_problems

        cache = Path(args.problems_cache)
        fields = int(tc.wants_fields())
        key = f"seed{tc.data_seed}_n{tc.n_train}_c{tc.clearance}_f{fields}_s{tc.map_size}"
        if cache.is_file():
            with np.load(cache) as z:
                if z["key"].item() == key:
                    problems = {k: z[k] for k in z.files if k != "key"}
        if problems is None:
            problems = make_problems(
                tc.data_seed,
                tc.n_train,
                clearance=tc.clearance,
                fields=tc.wants_fields(),
                **tc.problem_kw(),
            )
            cache.parent.mkdir(parents=True, exist_ok=True)
            np.savez(cache, key=np.array(key), **problems)
    total = None if args.max_total_s is None else args.max_total_s - (time.perf_counter() - t0)
    state = train(
        tc,
        args.run_dir,
        problems=problems,
        max_wall_s=args.max_wall_s,
        max_total_s=total,
        resume_from=args.resume_from,
        state_out=args.state_out,
    )
    print(f"trained to step {int(state.step)}; model checkpoint in {Path(args.run_dir) / 'model'}")
    return 0


def _write_sheet(path, frames, n: int = 4) -> None:
    """``--sheet``: ``n`` frames of the episode, evenly spaced, one above the other, as a PNG."""
    if not path:
        return
    import cv2
    import numpy as np

    idx = np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    sheet = np.concatenate([frames[i] for i in idx], axis=0)
    cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(sheet), cv2.COLOR_RGB2BGR))


def _planned_video(args, cfg) -> int:
    """``dippest video --planner dippest``: one robot plans with DiPPeST from its head camera
    every frame and walks the plan (``mjx_env.planned``); each frame draws its own plan."""
    from functools import partial

    import jax

    from dippest_jax.local.dippest import DiPPeSTConfig
    from dippest_jax.planner import load_planner
    from mjx_env.kinematic import reset
    from mjx_env.planned import PlannedConfig, episode_states, make_planned_rollout
    from mjx_env.video import write_episode

    if args.seconds <= 0 or args.fps <= 0:
        print(f"dippest video: --seconds, --fps: expected > 0, got {args.seconds}, {args.fps}",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        planner = load_planner(args.checkpoint)
    except (FileNotFoundError, ValueError) as e:
        print(f"dippest video: --checkpoint: {e}", file=sys.stderr)
        return 2
    glob = None
    if args.global_checkpoint:
        try:
            glob = load_planner(args.global_checkpoint)
        except (FileNotFoundError, ValueError) as e:
            print(f"dippest video: --global-checkpoint: {e}", file=sys.stderr)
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
    k_env, k_plan = jax.random.split(jax.random.key(args.seed))
    envs = jax.vmap(partial(reset, cfg))(k_env[None])
    rollout = make_planned_rollout(cfg, pcfg)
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


def _cmd_video(args) -> int:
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
    if args.planner == "dippest":
        if args.env.startswith("policy_"):
            print("dippest video: --planner dippest: kinematic_* worlds only", file=sys.stderr)
            return 2
        return _planned_video(args, cfg)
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dippest", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    guide = (
        "obstacle-cost guidance scale (dippest_jax.guidance; 0 = off, the paper's sampler; "
        "30 recommended)"
    )
    pl = sub.add_parser("plan", help="plan a global path on a map image and write an overlay PNG")
    pl.add_argument("image", nargs="?", help="map image (white = free); default: bundled example")
    pl.add_argument("--start", type=_point, help="start pixel 'x,y' (x = column, y = row)")
    pl.add_argument("--goal", type=_point, help="goal pixel 'x,y'")
    pl.add_argument("--out", default="out/plan.png", help="overlay PNG (default: out/plan.png)")
    pl.add_argument("--json", help="also write the path and its scores as JSON")
    pl.add_argument("--checkpoint", help="checkpoint folder (default: the shipped checkpoint)")
    pl.add_argument("--scheduler", choices=("ddim", "ddpm"), default="ddim")
    pl.add_argument("--steps", type=int, default=10, help="denoising steps (default 10)")
    pl.add_argument("--samples", type=int, default=8, help="samples, best valid kept (default 8)")
    pl.add_argument("--horizon", type=int, help="path points T, a multiple of 8 (default: auto)")
    no_pin = "do not pin the path's endpoints while sampling (pinned by default)"
    pl.add_argument("--no-inpaint", dest="inpaint", action="store_false", help=no_pin)
    pl.add_argument("--guidance", type=_nonneg_float, default=0.0, help=guide)
    pl.add_argument("--seed", type=int, default=0)
    pl.set_defaults(func=_cmd_plan)

    cv = sub.add_parser(
        "convert", help="convert a torch DiPPeR checkpoint to this library's format"
    )
    cv.add_argument("input", help="torch file: state_dict, ModuleDict state or workspace payload")
    cv.add_argument("output", help="output checkpoint folder")
    cv.add_argument("--fp16", action="store_true", help="store weights in float16")
    cv.add_argument("--image-size", help="network input 'H,W' if not 100,100")
    cv.add_argument("--n-groups", type=int, help="U-Net GroupNorm groups if not 8")
    unpickle = "let torch unpickle objects (workspace payloads; trusted files only)"
    cv.add_argument("--allow-pickle", action="store_true", help=unpickle)
    cv.set_defaults(func=_cmd_convert)
    lo = sub.add_parser("local", help="run DiPPeST on recorded frames and write an overlay video")
    lo.add_argument("frames", help="a video file or a folder of images (all the same size)")
    lo.add_argument("--start", type=_point, required=True, help="robot pixel 'x,y' in the frame")
    lo.add_argument("--goal", type=_point, required=True, help="goal pixel 'x,y' in frame 0")
    lo.add_argument("--out", default="out/local.mp4", help="overlay MP4 (default out/local.mp4)")
    lo.add_argument("--checkpoint", help="checkpoint folder (default: the shipped checkpoint)")
    lo.add_argument(
        "--global-checkpoint",
        help="another checkpoint folder for frame 0's global plan (default: --checkpoint's)",
    )
    lo.add_argument("--steps", type=int, default=10, help="DDIM steps (default 10)")
    lo.add_argument("--max-frames", type=int, help="use only the first N frames")
    lo.add_argument("--guidance", type=_nonneg_float, default=0.0, help=guide)
    lo.add_argument("--seed", type=int, default=0)
    lo.set_defaults(func=_cmd_local)

    vi = sub.add_parser(
        "video",
        help="render an episode (chase view beside the head camera) to MP4",
        description="The follower tracks the straight start-goal line (--planner line, a "
        "visual check of the world, the camera and the follower) or DiPPeST's local plans, made "
        "every frame from the robot's camera with the shipped checkpoint (--planner dippest, "
        "kinematic_* worlds). Third-person chase view on the left, the robot's camera on the "
        "right, the path in green. kinematic_* worlds move the base exactly; policy_* worlds "
        "walk the trained Go1 policy in MJX (needs brax).",
    )
    vi.add_argument(
        "--planner",
        default="line",
        choices=("line", "dippest"),
        help="line: the straight start-goal line; dippest: plan every frame (kinematic_*)",
    )
    vi.add_argument(
        "--checkpoint", help="DiPPeR checkpoint for --planner dippest (default: shipped)"
    )
    vi.add_argument(
        "--global-checkpoint",
        help="another checkpoint for --planner dippest's first-frame global plan "
        "(default: --checkpoint's)",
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
    vi.set_defaults(func=_cmd_video)

    tr = sub.add_parser("train", help="train a DiPPeR checkpoint on generated maps")
    tr.add_argument("--config", help="TrainConfig JSON (see experiments/configs), or 'tiny'")
    tr.add_argument("--run-dir", default="out/run", help="run folder (resumes if it has state)")
    tr.add_argument("--steps", type=int, help="override the config's step count")
    tr.add_argument(
        "--max-wall-s", type=float, help="stop (resumably) after this many seconds of training"
    )
    tr.add_argument(
        "--max-total-s",
        type=float,
        help="stop (resumably) once the command has run this long, data and compiling included",
    )
    tr.add_argument(
        "--problems-cache",
        help="an .npz file: reuse the generated training problems from it (or write it)",
    )
    tr.add_argument(
        "--init-from",
        help="warm start from this model checkpoint folder's weights (fresh optimiser)",
    )
    tr.add_argument(
        "--resume-from",
        help="continue a run from a compact state folder (written by --state-out) when the "
        "run folder holds no state of its own",
    )
    tr.add_argument(
        "--state-out",
        help="also write the final training state here as a few files under 16 MiB "
        "(params, EMA, optimiser), for --resume-from on another machine",
    )
    tr.set_defaults(func=_cmd_train)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
