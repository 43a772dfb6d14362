"""Write a map-reading checkpoint that runs its trained network on larger input images.

    python experiments/rescale_checkpoint.py --checkpoint checkpoints/dipper_wave_small \
        --image-size 100 --propagate 128 --out checkpoints/dipper_wave

The encoder is convolutional and average-pooled and the wavefront's sweep count is no weight,
so the same weights run on images of another size (``LayoutConfig.image_size``) with another
sweep count (``LocalConfig.propagate``: at least the cells of the longest route, so twice the
sweeps for twice the side). A network trained on 50 px images then sees walls one pixel thick
that the 50 px resize halved. The weights are copied unchanged (same dtype); the metadata keeps
the source's training record and schedule, with ``--buckets`` replacing its horizon buckets if
given, and records what was changed under ``metadata.rescaled_from``. The recorded guidance is
kept: re-pick it for the new size with ``experiments/sweep_guidance.py --record``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--checkpoint", default="checkpoints/dipper_wave_small")
    p.add_argument("--image-size", type=int, required=True, help="the network's input side, px")
    p.add_argument("--propagate", type=int, help="wavefront sweeps (default: the source's)")
    p.add_argument("--buckets", default="", help="horizon buckets, e.g. 32,64,96,128")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if a.image_size < 16:
        p.error(f"--image-size: expected an int >= 16, got {a.image_size}")
    try:
        buckets = [int(v) for v in a.buckets.split(",") if v.strip()]
    except ValueError:
        p.error(f"--buckets: expected comma-separated ints, e.g. 32,64,96,128, got {a.buckets!r}")
    if any(b < 8 for b in buckets):
        p.error(f"--buckets: expected horizons >= 8, got {buckets}")

    from dippest_jax.io import checkpoint

    src = Path(a.checkpoint)
    cfg, params = checkpoint.load(src)
    sidecar = json.loads((src / checkpoint.CONFIG_FILE).read_text())
    if cfg.local is None:
        p.error(f"--checkpoint: {src} is not a map-reading (LocalConfig) network")
    if a.propagate is not None and (a.propagate < 1 or not cfg.local.propagate):
        p.error(
            f"--propagate: expected a sweep count >= 1 for a network with propagated fields, "
            f"got {a.propagate} (the source's propagate: {cfg.local.propagate})"
        )
    size = (a.image_size, a.image_size)
    local = cfg.local
    if a.propagate is not None:
        local = dataclasses.replace(local, propagate=a.propagate)
    new = cfg.replace(layout=dataclasses.replace(cfg.layout, image_size=size), local=local)
    meta = dict(sidecar.get("metadata") or {})
    old_buckets = (meta.get("schedule") or {}).get("horizon_buckets")
    if buckets:
        meta["schedule"] = {**(meta.get("schedule") or {}), "horizon_buckets": buckets}
    meta["rescaled_from"] = {
        "checkpoint": str(a.checkpoint),
        "image_size": list(cfg.layout.image_size),
        "propagate": cfg.local.propagate,
        "horizon_buckets": old_buckets,
    }
    out = checkpoint.save(a.out, new, params, sidecar["weights_dtype"], metadata=meta)
    print(
        f"{src} ({cfg.layout.image_size[0]} px, {cfg.local.propagate} sweeps) -> {out} "
        f"({a.image_size} px, {new.local.propagate} sweeps, buckets "
        f"{meta.get('schedule', {}).get('horizon_buckets')})"
    )


if __name__ == "__main__":
    main()
