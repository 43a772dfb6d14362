"""Where DiPPeST's closed-loop episodes touch an obstacle, and what the frames before planned
(the kinematic world of ``dippest eval-sim``, its scenes and seeds): for each episode, the first
frame at which the robot's disc touches an obstacle, and for that frame and the three before it
the robot's clearance and its nearest obstacle (0: the blocker on the start-goal line), the
planner's validity flag, the smallest clearance of the local plan's
floor points (deprojected with the depth image) and the clearance of its last point, the local
goal. A plan through an obstacle's footprint has a clearance <= 0.

    python experiments/diagnose_collisions.py --episodes 8 --frames 60 --out out/diagnose.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from dippest_jax.cli._args import frame_guidance_spec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=60, help="frames to run (5 a simulated s)")
    ap.add_argument("--setting", default="static_medium")
    ap.add_argument("--blockers", type=int, default=1)
    ap.add_argument("--blocker-height", type=float, default=0.0, help="as dippest eval-sim's")
    ap.add_argument("--margin", type=float, default=0.0, help="as dippest eval-sim's (m)")
    ap.add_argument("--fallback", choices=("keep", "stop", "floor"), default="keep")
    ap.add_argument("--tracker", choices=("lk", "odometry"), default="lk")
    ap.add_argument("--goal-turn", type=float, help="as dippest eval-sim's (rad)")
    ap.add_argument("--check-region", choices=("roi", "frame"), default="roi")
    ap.add_argument(
        "--guidance", type=frame_guidance_spec, default="none", help="'recorded', 'none' or a scale"
    )
    ap.add_argument(
        "--global-guidance", type=frame_guidance_spec, help="the frame-0 plan's (default: same)"
    )
    ap.add_argument("--checkpoint", help="DiPPeR checkpoint (default: the shipped one)")
    ap.add_argument("--out", help="JSON of the per-episode rows")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    from dippest_jax.planning.planner import load_planner
    from dippest_jax.sim import evaluate as E
    from dippest_jax.sim.planned import make_planned_rollout
    from mjx_env import world as W
    from mjx_env.kinematic import obstacle_clearance
    from mjx_env.scene import scene_at

    n = args.episodes
    cfg = E.SimEvalConfig(
        episodes=n,
        chunk=n,
        methods=("dippest",),
        settings=(args.setting,),
        ablations=(),
        blockers=args.blockers,
        blocker_height=args.blocker_height,
        margin=args.margin,
        planner=E.PlannerKnobs(
            guidance=args.guidance,
            global_guidance=args.global_guidance,
            fallback=args.fallback,
            check_region=args.check_region,
            tracker=args.tracker,
            goal_turn=args.goal_turn,
        ),
    )
    planner = load_planner(args.checkpoint)
    cell = E.Cell("dippest", args.setting)
    env_cfg = E.cell_env(cfg, cell)
    pcfg = dataclasses.replace(E.planned_config(cfg, planner, env_cfg), n_frames=args.frames)
    k_env, k_plan = E.episode_keys(cfg.seed, cell, 0, n)
    envs = jax.vmap(lambda k: W.reset(env_cfg, k))(k_env)
    roll = jax.jit(make_planned_rollout(env_cfg, pcfg, env_chunk=None))
    _, log = roll(planner.params, envs, k_plan, None)
    pose, t = np.asarray(log.pose), np.asarray(log.time)
    valid, pxy, pok = np.asarray(log.valid), np.asarray(log.path_xy), np.asarray(log.path_ok)
    radius = env_cfg.robot_radius
    rows = []

    # clearance [E, F] of the robot and [E, F, T] of the plan's floor points, at each frame's time
    def clear_at(scene, time, xy):
        return jax.vmap(obstacle_clearance, (None, 0))(scene_at(scene, time), xy)

    def nearest_at(scene, time, xy):  # the index of the obstacle nearest xy [2]
        sc = scene_at(scene, time)
        one = lambda i: obstacle_clearance(
            sc.replace(active=sc.active & (jnp.arange(n_obs) == i)), xy
        )
        return jnp.argmin(jax.vmap(one)(jnp.arange(n_obs)))

    n_obs = envs.scene.active.shape[-1]
    per_frame = jax.vmap(clear_at, (None, 0, 0))  # over frames
    nearest_all = np.asarray(
        jax.vmap(jax.vmap(nearest_at, (None, 0, 0)))(envs.scene, t, pose[..., :2])
    )
    robot_all = np.asarray(jax.vmap(per_frame)(envs.scene, t, pose[..., None, :2]))[..., 0]
    plan_all = np.asarray(jax.vmap(per_frame)(envs.scene, t, pxy))
    for e in range(n):
        robot = robot_all[e]
        hit = np.nonzero(robot < radius)[0]
        row = {"episode": e, "first_contact_frame": int(hit[0]) if len(hit) else None}
        frames = []
        if len(hit):
            for f in range(max(0, int(hit[0]) - 3), int(hit[0]) + 1):
                plan = plan_all[e, f][pok[e, f]].tolist() or [float("nan")]
                frames.append(
                    {
                        "frame": f,
                        "time_s": round(float(t[e, f]), 2),
                        "robot_clearance_m": round(float(robot[f]), 3),
                        "valid": bool(valid[e, f]),
                        "plan_min_clearance_m": round(min(plan), 3),
                        "local_goal_clearance_m": round(plan[-1], 3),
                        "obstacle": int(nearest_all[e, f]),  # the nearest (0: the blocker)
                    }
                )
        row["frames"] = frames
        rows.append(row)
        print(f"episode {e}: first contact at frame {row['first_contact_frame']}")
        for fr in frames:
            print("   ", fr)
    # the tracked goal against the goal's true pixel at the same pose (the tracker's error)
    from dippest_jax.sim.planned import goal_pixel

    env0 = jax.tree.map(lambda a: a[:, None], envs)
    true_goal = jax.vmap(jax.vmap(lambda e, p: goal_pixel(env_cfg, e.replace(pose=p)), (None, 0)))(
        jax.tree.map(lambda a: a[:, 0], env0), log.pose
    )
    goal_err = np.linalg.norm(np.asarray(log.goal_px) - np.asarray(true_goal), axis=-1)  # [E, F]
    kept = np.asarray(log.n_kept)  # [E, F]
    at = [f for f in (0, 4, 9, 19, 39) if f < kept.shape[1]]
    mean_kept = [round(float(kept[:, f].mean()), 1) for f in at]
    n_wp = pcfg.planner.n_waypoints
    print(f"tracked waypoints kept after frames {[f + 1 for f in at]}: {mean_kept} of {n_wp}")
    med_err = [round(float(np.median(goal_err[:, f])), 1) for f in at]
    print(f"tracked goal's error (px, median over episodes) after those frames: {med_err}")
    hits = [r for r in rows if r["first_contact_frame"] is not None]
    last = [r["frames"][-2] for r in hits if len(r["frames"]) > 1]  # the frame before contact
    summary = {
        "episodes": n,
        "touched": len(hits),
        "valid_plan_through_an_obstacle_before_contact": sum(
            fr["valid"] and fr["plan_min_clearance_m"] <= 0.0 for fr in last
        ),
        "local_goal_within_robot_radius_before_contact": sum(
            fr["local_goal_clearance_m"] < radius for fr in last
        ),
        "robot_radius_m": radius,
        "waypoints_kept_after_frame": {f + 1: round(float(kept[:, f].mean()), 2) for f in at},
        "goal_error_px_after_frame": {f + 1: m for f, m in zip(at, med_err, strict=True)},
    }
    blocker = [r for r in hits if r["frames"][-1]["obstacle"] == 0]
    summary["first_contact_with_the_blocker"] = len(blocker)
    print(summary)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        info = {"args": vars(args), "summary": summary, "rows": rows}
        Path(args.out).write_text(json.dumps(info, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
