"""What ``dippest eval-sim --margin M`` shows the planner: head-camera images of the kinematic
world's scenes (``static_medium``, one blocker on the start-goal line), each beside itself with
every obstacle widened by M metres on the floor (``dippest_jax.sim.margin.inflate``, from the
depth image).

    python experiments/plot_margin.py --margin 0.3 --out docs/margin_views.png
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--margin", type=float, default=0.3, help="m (default 0.3)")
    ap.add_argument("--setting", default="static_medium")
    ap.add_argument("--blocker-height", type=float, default=0.1, help="as dippest eval-sim's")
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--scale", type=int, default=2, help="pixels a camera pixel in the picture")
    ap.add_argument("--out", default="out/margin_views.png")
    args = ap.parse_args(argv)
    if args.margin < 0:
        ap.error(f"--margin: expected a distance in m >= 0, got {args.margin}")

    import cv2
    import jax
    import numpy as np

    from dippest_jax.sim.margin import inflate
    from mjx_env.kinematic import head_camera_pose, observe, reset
    from mjx_env.registry import make_env
    from mjx_env.scene import random_scene

    env = make_env(f"kinematic_{args.setting}")
    sc_cfg = dataclasses.replace(env.scene, blockers=1, blocker_height=args.blocker_height)
    env = dataclasses.replace(env, scene=sc_cfg)
    rows = []
    for i in range(args.scenes):
        k = jax.random.key(i)
        st = reset(env, k, random_scene(sc_cfg, k))
        rgb, depth = observe(env, st)
        out, _ = inflate(env.camera, head_camera_pose(env, st), rgb, depth, args.margin)
        rows.append(np.concatenate([np.asarray(rgb), np.asarray(out)], 1))
    img = np.concatenate(rows, 0)[..., ::-1]
    s = args.scale
    img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(args.out, img)
    print(f"wrote {args.out}: {args.scenes} scenes, left as seen, right widened by {args.margin} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
