"""On the card: the fused step's variants against the GEMM convolutions, end to end.

The CPU tests run the Pallas kernels in Pallas' interpreter, which cannot show a fault of the
compiled kernels (memory ordering between programs, Triton's lowering). This samples the same
problem with the shipped checkpoint through the whole sampler, with ``conv_impl="matmul"``
(the reference) and with the fused step under each knob setting (``fused.SPLIT_FUSE``,
``fused.FUSED_TAIL``), same keys, and prints the largest path difference for DDIM-10 and
DDPM-100; writes JSON.

    python experiments/check_fused_gpu.py --out out/check_fused_gpu.json
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--horizons", default="32,64,128")
    p.add_argument("--samples", type=int, default=4)
    p.add_argument("--out", default="out/check_fused_gpu.json")
    args = p.parse_args(argv)
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    import jax
    import jax.numpy as jnp
    import numpy as np

    from dippest_jax.diffusion.sampler import SamplerConfig, sample
    from dippest_jax.model import fused
    from dippest_jax.planning.planner import load_planner

    planner = load_planner(args.checkpoint)
    cfg, params = planner.cfg, planner.params
    img = jax.random.uniform(jax.random.key(1), (1, *cfg.layout.image_size, 3))
    s, g = jnp.array([[-0.6, -0.5]]), jnp.array([[0.5, 0.7]])
    keys = jax.random.split(jax.random.key(7), 1)
    knobs = {"split": {"SPLIT_FUSE": False, "FUSED_TAIL": False},
             "split_fuse": {"SPLIT_FUSE": True, "FUSED_TAIL": False},
             "tail": {"SPLIT_FUSE": False, "FUSED_TAIL": True},
             "split_fuse+tail": {"SPLIT_FUSE": True, "FUSED_TAIL": True}}  # fmt: skip
    info = dict(device=jax.devices()[0].device_kind, jax=jax.__version__)
    rows = []
    for sched, steps in (("ddim", 10), ("ddpm", 100)):
        for t in [int(v) for v in args.horizons.split(",")]:
            scfg = SamplerConfig(sched, steps, t, args.samples, inpaint=True, conv_impl="matmul")
            ref = np.asarray(sample(cfg, scfg, params, img, s, g, keys))
            for name, kv in knobs.items():
                old = {k: getattr(fused, k) for k in kv}
                for k, v in kv.items():
                    setattr(fused, k, v)
                fused_cfg = scfg.replace(conv_impl="pallas")
                try:  # traced under the knobs
                    got = np.asarray(sample(cfg, fused_cfg, params, img, s, g, keys))
                finally:
                    for k, v in old.items():
                        setattr(fused, k, v)
                diff = float(np.max(np.abs(got - ref)))
                finite = bool(np.isfinite(got).all())
                row = dict(scheduler=f"{sched}{steps}", horizon=t, variant=name)
                rows.append({**row, "max_abs_path_diff": diff, "finite": finite})
                print(
                    f"{info['device']} {sched}{steps} T={t:4d} {name:16s} max|path diff| "
                    f"{diff:.2e} (paths in [-1, 1]), finite {finite}",
                    flush=True,
                )
                Path(args.out).parent.mkdir(parents=True, exist_ok=True)
                Path(args.out).write_text(json.dumps({"info": info, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
