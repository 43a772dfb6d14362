"""Distil a DiPPeR checkpoint into a few-step student (progressive distillation, arXiv
2202.00512; ``dippest_jax.training.distill``):

    python experiments/distill_student.py --teacher checkpoints/dipper_bw --out out/student \
        --teacher-steps 16 --student-steps 2 --steps-per-round 2000

Each round halves the DDIM steps (16 -> 8 -> 4 -> 2 here); the student samples with
``scheduler="ddim-trailing"`` and the recorded step count (its ``config.json`` metadata).
Then ``experiments/bench_quality.py --student OUT`` puts it in the quality-latency table.
"""

from __future__ import annotations

import argparse
import dataclasses

from dippest_jax.training.distill import DistillConfig, distill


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--teacher", default="checkpoints/dipper_bw")
    p.add_argument("--out", default="out/student")
    d = DistillConfig()
    for f in dataclasses.fields(DistillConfig):
        p.add_argument("--" + f.name.replace("_", "-"), type=type(getattr(d, f.name)),
                       default=getattr(d, f.name))  # fmt: skip
    args = p.parse_args(argv)
    dc = DistillConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(DistillConfig)})
    rec = distill(args.teacher, args.out, dc)
    last = rec["rounds"][-1]["log"][-1]
    print(f"student of {dc.rounds[-1]} steps -> {args.out} (last loss {last['loss']:.5f}, "
          f"{rec['wall_s']:.0f} s)")  # fmt: skip


if __name__ == "__main__":
    main()
