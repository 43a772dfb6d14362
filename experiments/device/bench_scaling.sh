#!/usr/bin/env bash
# Multi-GPU scaling (issue: sharded planning and simulation), for a kind with several GPUs
# (~10 minutes on 4 GPUs):
#   bash experiments/device/bench_scaling.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
part 330 python experiments/bench_scaling.py --devices 1,2,4,8 --batches 4096,16384 \
  --schedulers ddim10,ddpm100 --skip-rollout --reps 3 --out $res/bench_scaling_plan.json
part 150 python experiments/bench_scaling.py --devices 1,2,4,8 --batches 4096,16384 \
  --skip-plan --rollout-steps 20 --reps 3 --out $res/bench_scaling_rollout.json
# the closed loop with DiPPeST in it (dippest_jax.sim.planned, S13): 5 frames after the global plan
part 150 python experiments/bench_scaling.py --devices 1,2,4,8 --batches 1024,4096 \
  --skip-plan --skip-rollout --planned-frames 5 --reps 3 --out $res/bench_scaling_planned.json
