"""Where a closed-loop frame's time goes (the loop of ``dippest eval-sim``,
``dippest_jax.sim.evaluate``): for each batch size, the head-camera render alone, the whole
planning step (render + DiPPeST + deprojection) and the walk (``steps_per_frame`` control steps
of the world), each synchronised and timed apart, and the 30-s-episode wall time they imply.

    python experiments/bench_sim.py --world legged --envs 1,64,1024 --out out/bench_sim.json

The shipped checkpoint (``--checkpoint``), DDIM-10 with R = 3, the checkpoint's horizon buckets
(``--buckets`` to change them: under the batch's vmap every bucket is sampled for every
environment, so each bucket costs its share), 100x100 camera, ``static_medium`` scenes, planning
at 5 Hz (10 control steps a frame). Compile time apart; then the median of ``--reps`` frames.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from common import add_common_args, run_info

from dippest_jax.sim.names import METHODS


def report(rows, info) -> str:
    out = [
        f"Card: {info['device']}; jax {info['jax']}; {info['world']} world; checkpoint "
        f"{info['checkpoint']}; buckets {info['buckets']} (groups of "
        f"{info.get('bucket_group')}); {info['steps_per_frame']} control "
        "steps a frame; a 30 s episode = 150 frames.",
        "",
        "| envs | render ms | plan ms | walk ms | frame ms | env-frames / s | 1,024 x 30 s "
        "episodes (s) | compile s |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        out.append(
            f"| {r['envs']} | {r['render_ms']:.1f} | {r['plan_ms']:.1f} | {r['walk_ms']:.1f} | "
            f"{r['frame_ms']:.1f} | {r['env_frames_per_s']:.0f} | {r['s_per_1024_episodes']:.0f} "
            f"| {r['compile_s']:.1f} |"
        )
    return "\n".join(out)


def _timed(reps, fn, *args):
    import jax

    ts = []
    out = None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--world", default="kinematic", choices=("kinematic", "legged"))
    p.add_argument("--envs", default="1,64,1024")
    p.add_argument("--buckets", default="", help="horizon buckets (default: the checkpoint's)")
    p.add_argument("--method", default="dippest", choices=METHODS)
    p.add_argument(
        "--bucket-group",
        default="256",
        help="ExecConfig.bucket_group: sorted groups of this many environments, or 'none' "
        "(every bucket for every environment)",
    )
    p.add_argument("--policy", help="Go1 policy folder (default: checkpoints/go1_policy)")
    p.add_argument("--report", help="print the table of this JSON file and stop")
    add_common_args(p, "out/bench_sim.json", reps=5, budget=400.0)
    a = p.parse_args(argv)
    if a.report:
        d = json.loads(Path(a.report).read_text())
        print(report(d["rows"], d["info"]))
        return

    import dataclasses

    import jax

    from dippest_jax.planning.planner import load_planner
    from dippest_jax.sim import evaluate as E
    from mjx_env import world as W

    planner = load_planner(a.checkpoint)
    buckets = tuple(int(v) for v in a.buckets.split(",") if v) or None
    cfg = E.SimEvalConfig(world=a.world, planner=E.PlannerKnobs(horizon_buckets=buckets))
    cell = E.Cell(a.method, "static_medium")
    env_cfg = E.cell_env(cfg, cell)
    pcfg = E.planned_config(cfg, planner, env_cfg)
    group = None if a.bucket_group.lower() == "none" else int(a.bucket_group)
    d = pcfg.planner
    pcfg = dataclasses.replace(
        pcfg, planner=dataclasses.replace(d, exec=d.exec.replace(bucket_group=group))
    )
    world = env_cfg
    if a.world == "legged":
        from mjx_env.legged import load_policy, make_world

        world = make_world(env_cfg, load_policy(a.policy)[0])
    info = run_info(
        planner.source,
        bucket_group=group,
        world=a.world,
        method=a.method,
        buckets=list(pcfg.planner.horizon_buckets),
        steps_per_frame=pcfg.steps_per_frame,
    )
    rows, t_start = [], time.perf_counter()
    for n in [int(v) for v in a.envs.split(",")]:
        if time.perf_counter() - t_start > a.budget:
            print(f"budget spent: {n} envs not run", flush=True)
            break
        t0 = time.perf_counter()
        init_f, plan_f, walk_f = E.make_episode_fns(world, a.method, pcfg, cfg, n)
        k_env, k_plan = E.episode_keys(0, cell, 0, n)
        envs = jax.jit(jax.vmap(lambda k: W.reset(world, k)))(k_env)
        carry, tally = init_f(planner.params, planner.params, envs, k_plan)
        envs2, carry, xy, ok, tally = plan_f(planner.params, envs, carry, tally)
        jax.block_until_ready(walk_f(envs2, xy, ok))
        obs = jax.jit(jax.vmap(lambda e: W.observe(world, e)))
        jax.block_until_ready(obs(envs))
        compile_s = time.perf_counter() - t0
        r_s, _ = _timed(a.reps, obs, envs)
        p_s, (envs2, carry, xy, ok, tally) = _timed(
            a.reps, plan_f, planner.params, envs, carry, tally
        )
        w_s, _ = _timed(a.reps, walk_f, envs2, xy, ok)
        frame = p_s + w_s
        row = {
            "envs": n,
            "render_ms": 1e3 * r_s,
            "plan_ms": 1e3 * p_s,
            "walk_ms": 1e3 * w_s,
            "frame_ms": 1e3 * frame,
            "env_frames_per_s": n / frame,
            "s_per_1024_episodes": 150 * frame * max(1.0, 1024 / n),
            "compile_s": compile_s,
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps({"info": info, "rows": rows}, indent=1))
    print(report(rows, info))


if __name__ == "__main__":
    main()
