"""World benchmark: env steps/s with and without the head camera, and camera frames/s, for the
``kinematic`` and the ``policy`` locomotion modes.

    python experiments/bench_env.py --envs 1024,4096,8192 --res 100x100,160x120,320x240 \
        --modes kinematic,policy --out out/bench_env.json

The policy mode (needs brax) runs the trained policy of ``--policy`` (default the shipped
``checkpoints/go1_policy``): one step is one control step of 0.02 s (the policy's forward pass,
four MJX physics steps and the contact test against the scene).

Times one jitted, vmapped call of ``step`` (and ``observe``) over all environments: compile
separately, then the median of repeats, synchronised with ``jax.block_until_ready``. Scenes have
``--obstacles`` primitive slots (static_medium density).
"""

import argparse
import dataclasses
import json
import statistics
import time
from pathlib import Path


def timed(fn, *args, reps=10):
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return out, first, statistics.median(ts)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", default="1024,4096,8192")
    p.add_argument("--res", default="100x100,160x120,320x240")
    p.add_argument("--obstacles", type=int, default=25)
    p.add_argument("--reps", type=int, default=10)
    p.add_argument(
        "--chunk-pixels", type=float, default=1.024e7, help="pixels rendered at once (memory)"
    )
    p.add_argument("--modes", default="kinematic", help="comma list of kinematic, policy")
    p.add_argument("--policy", default="checkpoints/go1_policy", help="policy folder")
    p.add_argument("--out", default="out/bench_env.json")
    args = p.parse_args(argv)

    import jax
    import jax.numpy as jnp

    from mjx_env.camera import d435i
    from mjx_env.kinematic import EnvConfig, make_batched
    from mjx_env.scene import make_scene_config

    modes = args.modes.split(",")
    for m in modes:
        if m not in ("kinematic", "policy"):
            p.error(f"--modes: expected a comma list of kinematic, policy; got {m!r}")
    policy = None
    if "policy" in modes:
        from mjx_env.legged import load_policy

        policy, _ = load_policy(args.policy)

    dev = jax.devices()[0]
    rows = []
    scene = dataclasses.replace(make_scene_config("static_medium"), n_obstacles=args.obstacles)
    for mode, res in ((m, r) for m in modes for r in args.res.split(",")):
        w, h = (int(v) for v in res.split("x"))
        cfg = EnvConfig(scene=scene, camera=d435i(w, h))
        # environments rendered at once: ~1e7 pixels (1024 envs at 100x100), to bound memory
        chunk = max(1, int(args.chunk_pixels) // (w * h))
        if mode == "kinematic":
            reset_b, step_b, obs_b = make_batched(cfg, render_chunk=chunk)
        else:
            from mjx_env import legged

            world = legged.make_world(cfg, policy)
            reset_b, step_b, obs_b = legged.make_batched(world, render_chunk=chunk)
        for n in (int(v) for v in args.envs.split(",")):
            states = reset_b(jax.random.split(jax.random.key(0), n))
            tw = jnp.tile(jnp.array([0.5, 0.0, 0.1]), (n, 1))
            _, c_step, t_step = timed(step_b, states, tw, reps=args.reps)
            _, c_obs, t_obs = timed(obs_b, states, reps=args.reps)
            row = dict(
                mode=mode,
                res=res,
                envs=n,
                step_ms=t_step * 1e3,
                steps_per_s=n / t_step,
                observe_ms=t_obs * 1e3,
                frames_per_s=n / t_obs,
                steps_per_s_with_camera=n / (t_step + t_obs),
                compile_s=c_step + c_obs,
                render_chunk=chunk,
                device=dev.device_kind,
            )
            rows.append(row)
            print(
                f"{dev.device_kind} {mode} {res} envs={n}: {row['steps_per_s']:.3g} steps/s, "
                f"{row['frames_per_s']:.3g} frames/s, "
                f"{row['steps_per_s_with_camera']:.3g} steps/s with camera",
                flush=True,
            )
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.out).write_text(json.dumps({"jax": jax.__version__, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
