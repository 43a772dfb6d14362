"""Write a map-reading checkpoint that runs its trained network on larger input images.

    python experiments/rescale_checkpoint.py --checkpoint out/wave_small \
        --image-size 100 --propagate 128 --out checkpoints/dipper_wave

(``out/wave_small``: ``dipper_wave_small``, the 50 px network, from git history, e.g.
``git show fcc6975:checkpoints/dipper_wave_small/params.msgpack``, and its ``config.json``.)
The encoder is convolutional and average-pooled and the wavefront's sweep count is no weight,
so the same weights run on images of another size (``LayoutConfig.image_size``) with another
sweep count (``LocalConfig.propagate``: at least the cells of the longest route, so twice the
sweeps for twice the side). A network trained on 50 px images then sees walls one pixel thick
that the 50 px resize halved. ``dippest_jax.io.checkpoint.rescale`` does the work: the weights
are copied unchanged (same dtype); the metadata keeps the source's training record and
schedule, with ``--buckets`` replacing its horizon buckets if given, and records what changed
under ``metadata.rescaled_from``. The recorded guidance is kept: re-pick it for the new size
with ``experiments/sweep_guidance.py --record``.
"""

from __future__ import annotations

import argparse


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="a map-reading checkpoint folder")
    p.add_argument("--image-size", type=int, required=True, help="the network's input side, px")
    p.add_argument("--propagate", type=int, help="wavefront sweeps (default: the source's)")
    p.add_argument("--buckets", default="", help="horizon buckets, e.g. 32,64,96,128")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    try:
        buckets = [int(v) for v in a.buckets.split(",") if v.strip()] or None
    except ValueError:
        p.error(f"--buckets: expected comma-separated ints, e.g. 32,64,96,128, got {a.buckets!r}")

    from dippest_jax.io import checkpoint

    src = checkpoint.load_config(a.checkpoint)[0]
    try:
        new, out = checkpoint.rescale(a.checkpoint, a.out, a.image_size, a.propagate, buckets)
    except ValueError as e:
        p.error(str(e))
    meta = checkpoint.load_config(out)[1]["metadata"]
    print(
        f"{a.checkpoint} ({src.layout.image_size[0]} px, {src.local.propagate if src.local else 0}"
        f" sweeps) -> {out} ({a.image_size} px, {new.local.propagate} sweeps, buckets "
        f"{(meta.get('schedule') or {}).get('horizon_buckets')})"
    )


if __name__ == "__main__":
    main()
