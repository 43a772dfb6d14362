"""Write the EMA weights of a compact training state as a model checkpoint.

    python experiments/export_state.py --config experiments/configs/dipper_local.json \
        --state OUT/state --out checkpoints/dipper_local [--record run.json]

The state is what ``dippest train --state-out`` writes (params, EMA and optimiser in files
under 16 MiB); the checkpoint is float16 with the noise schedule and horizon buckets in its
metadata. ``--record`` adds a JSON file's contents (the training runs: card, steps, wall time,
held-out success) to the metadata.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", required=True, help="the run's TrainConfig JSON")
    p.add_argument("--state", required=True, help="a compact state folder (state.json, ...)")
    p.add_argument("--out", required=True, help="the model checkpoint folder to write")
    p.add_argument("--record", help="a JSON file to keep in the checkpoint's metadata as 'runs'")
    args = p.parse_args(argv)

    from dippest_jax.training.train import TrainConfig, export_model

    tc = TrainConfig.from_dict(json.loads(Path(args.config).read_text()))
    meta = {"runs": json.loads(Path(args.record).read_text())} if args.record else {}
    out = export_model(tc, args.state, args.out, meta)
    print(f"model checkpoint in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
