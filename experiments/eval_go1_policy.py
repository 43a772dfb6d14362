"""Evaluate a trained Go1 policy (``experiments/train_go1_policy.py``) on flat ground.

    python experiments/eval_go1_policy.py --policy checkpoints/go1_policy --envs 1024 --seconds 20

Each environment gets one command (vx uniform in [-0.5, 1.0] m/s, yaw rate uniform in [-1, 1]
rad/s, vy = 0) for the whole episode. Reported: mean absolute error of the body-frame forward
velocity and of the yaw rate against the command (after the first second), and the fraction of
episodes that fall (the task's termination). Targets (issue: MJX world): <= 0.1 m/s,
<= 0.15 rad/s, falls < 1 % of 1024 episodes. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from train_go1_policy import _jax_compat  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--policy", default="checkpoints/go1_policy")
    ap.add_argument("--envs", type=int, default=1024)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--settle-s", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=123)
    ap.add_argument("--out", default="out/eval_go1_policy.json")
    args = ap.parse_args(argv)
    _jax_compat()

    import jax
    import jax.numpy as jnp

    from mjx_env.legged import load_policy
    from mjx_env.policy import JoystickConfig, make_env

    pdir = Path(args.policy)
    policy, _ = load_policy(pdir)
    env = make_env(JoystickConfig())
    n_steps = int(round(args.seconds / env.dt))
    settle = int(round(args.settle_s / env.dt))

    def episode(key):
        k_cmd, k_reset = jax.random.split(key)
        st = env.reset(k_reset, env.sample_command(k_cmd))

        def one(carry, _):
            st, fell = carry
            act, _ = policy(st.obs, jax.random.key(0))
            nxt = env.step(st, act)
            fell = fell | (nxt.done > 0)
            v, w = env.body_velocity(nxt.pipeline_state)
            cmd = st.info["command"]
            return (nxt, fell), (jnp.abs(v[0] - cmd[0]), jnp.abs(w[2] - cmd[2]), fell)

        (_, fell), (ev, ew, fell_t) = jax.lax.scan(one, (st, jnp.array(False)), None, n_steps)
        alive = ~fell_t[settle:]
        n = jnp.maximum(jnp.sum(alive), 1)
        return jnp.sum(ev[settle:] * alive) / n, jnp.sum(ew[settle:] * alive) / n, fell

    run = jax.jit(jax.vmap(episode))
    t0 = time.perf_counter()
    ev, ew, fell = jax.device_get(run(jax.random.split(jax.random.key(args.seed), args.envs)))
    wall = time.perf_counter() - t0
    res = {
        "policy": str(pdir),
        "envs": args.envs,
        "seconds": args.seconds,
        "vx_mae": float(ev[~fell].mean()) if (~fell).any() else float("nan"),
        "yaw_rate_mae": float(ew[~fell].mean()) if (~fell).any() else float("nan"),
        "fall_fraction": float(fell.mean()),
        "wall_s": wall,
        "device": jax.devices()[0].device_kind,
    }
    print(
        "| policy | envs | s | vx MAE m/s (<= 0.1) | yaw-rate MAE rad/s (<= 0.15) | falls (< 1 %) |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    print(
        f"| {pdir} | {args.envs} | {args.seconds:g} | {res['vx_mae']:.3f} | "
        f"{res['yaw_rate_mae']:.3f} | {100 * res['fall_fraction']:.1f} % |"
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
