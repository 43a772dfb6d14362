"""Train a DiPPeR checkpoint (a thin wrapper over ``dippest train``).

python experiments/train_dipper.py --config experiments/configs/dipper_bw.json --run-dir out/run
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dippest_jax.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]]))
