"""Render a kinematic episode to MP4: chase view beside the head camera, path overlaid.

    python experiments/render_episode.py --preset dynamic_medium --seconds 8 --out out/episode.mp4

The robot follows the straight start-goal line with the pure-pursuit follower (no planner):
a visual check of the world, the camera and the follower.
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--preset", default="static_medium")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--fps", type=int, default=10)
    p.add_argument("--res", default="96x72", help="camera WxH")
    p.add_argument("--out", default="out/episode.mp4")
    args = p.parse_args(argv)

    import jax
    import jax.numpy as jnp

    from mjx_env.camera import d435i
    from mjx_env.follower import FollowerConfig, follow
    from mjx_env.kinematic import EnvConfig, reset, step
    from mjx_env.scene import make_scene_config
    from mjx_env.video import write_episode

    w, h = (int(v) for v in args.res.split("x"))
    cfg = EnvConfig(scene=make_scene_config(args.preset), camera=d435i(w, h))
    fcfg = FollowerConfig()
    state = reset(cfg, jax.random.key(args.seed))
    path = jnp.linspace(state.scene.start[:2], state.scene.goal, 40)
    ok = jnp.ones(40, bool)

    @jax.jit
    def advance(st):
        def one(s, _):
            tw = follow(fcfg, path, ok, s.pose[:2], s.pose[2], s.scene.goal)
            return step(cfg, s, tw), None

        return jax.lax.scan(one, st, None, length=int(1 / (args.fps * cfg.dt)))[0]

    states = [state]
    for _ in range(int(args.seconds * args.fps)):
        states.append(advance(states[-1]))
    write_episode(cfg, states, args.out, path_xy=path, fps=args.fps)
    last = states[-1]
    print(
        f"{len(states)} frames -> {args.out}; reached={bool(last.reached)} "
        f"collided={bool(last.collided)} path {float(last.path_length):.2f} m"
    )


if __name__ == "__main__":
    main()
