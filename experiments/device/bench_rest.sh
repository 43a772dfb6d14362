#!/usr/bin/env bash
# The DiPPeST frame and kinematic-world tables of docs/benchmarks.md (~11 minutes; split it
# over two calls if the device time is short):
#   bash experiments/device/bench_rest.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
part 200 python experiments/bench_local.py --envs 1,64,1024,4096 --schedulers ddim10 --reps 5 \
  --budget 160 --out $res/bench_local_ddim10.json
part 100 python experiments/bench_local.py --envs 64,1024,4096 --schedulers ddim10 --reps 5 \
  --batch-horizon max --budget 70 --out $res/bench_local_ddim10_max.json
part 120 python experiments/bench_local.py --envs 1,64,1024 --schedulers ddpm100 --reps 3 \
  --budget 80 --out $res/bench_local_ddpm100.json
part 90 python experiments/bench_env.py --envs 1024,4096,8192 --res 100x100,160x120,320x240 \
  --reps 5 --out $res/bench_env.json
# the next session's additions: bf16 compute for the 1024-env target, and XLA's planned scratch
# memory per case (temp_gib in the JSON)
part 90 python experiments/bench_local.py --envs 1024 --schedulers ddim10 --reps 5 \
  --batch-horizon max --dtype bfloat16 --budget 60 --out $res/bench_local_ddim10_max_bf16.json
