"""Render a kinematic episode to MP4 (the same as ``dippest video``):

    python experiments/render_episode.py --env kinematic_dynamic_medium --seconds 8 \
        --out out/episode.mp4
"""

import sys

from dippest_jax.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["video", *sys.argv[1:]]))
