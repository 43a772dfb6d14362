#!/usr/bin/env bash
# S13's second call: the fused step's split rules around the new default (SPLIT_MIN_TERMS
# 256) at the buckets' horizons, the 1-env frame with the new default against the old rule
# (1,024), on-card correctness of the new default (check_fused_gpu.py), the frame in bf16, the
# step in bf16 with the rules, and a kernel profile of the frame with today's defaults
# (~9-10 minutes; a cut call keeps what it finished):
#   bash experiments/device/split_sweep.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
step="python experiments/bench_unet_step.py --paths 4 --horizons 32,64,128 --impls pallas --reps 5"
part 150 $step --pallas-variants \
  4:2048:2:8:1:1024,4:2048:2:8:1:128,4:2048:2:16:1:256,4:2048:2:16:1:128,4:1024:2:8:1:256,8:2048:2:8:1:256 \
  --out $res/unet_step_sweep.json
one="python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 --reps 20 --budget 50"
part 70 $one --out $res/bench_local_1env_min256.json
part 70 $one --fused-launch 4:2048:2:8:1:1024 --out $res/bench_local_1env_min1024.json
part 90 python experiments/check_fused_gpu.py --horizons 64 --out $res/check_fused_gpu.json
part 70 $one --dtype bfloat16 --out $res/bench_local_1env_bf16_min256.json
part 60 $step --dtype bfloat16 --pallas-variants 4:2048:2:8:1:1024,4:2048:2:16:1:256 \
  --out $res/unet_step_sweep_bf16.json
part 50 python experiments/profile_inference.py --frame --scheduler ddim10 --calls 5 --top 40 \
  --out $res/profile_frame_ddim10_split.json
