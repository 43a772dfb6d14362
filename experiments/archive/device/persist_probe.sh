#!/usr/bin/env bash
# S13's call: what a grid barrier costs against a kernel launch per stage
# (experiments/bench_grid_barrier.py: the case for one persistent kernel per U-Net step), the
# 1-env frame in float32 and bf16 (same run), the fused step in bf16, then the parts of
# split_steps.sh that S12 did not reach (~8-9 minutes; a cut call keeps what it finished):
#   bash experiments/device/persist_probe.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
part 90 python experiments/bench_grid_barrier.py --programs 16,64,128 --stages 2000 \
  --out $res/bench_grid_barrier.json
one="python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 --reps 20 --budget 50"
part 75 $one --out $res/bench_local_1env_f32.json
part 75 $one --dtype bfloat16 --out $res/bench_local_1env_bf16.json
part 60 python experiments/bench_unet_step.py --paths 4 --horizons 32,64,128 --impls matmul,pallas \
  --dtype bfloat16 --reps 5 --out $res/unet_step_bf16.json
inf="python experiments/bench_inference.py --framework jax --budget 40"
inf="$inf --cases dipper:ddpm100:float32:1,dipper:ddim10:float32:1"
part 60 $inf --conv-impl pallas --out $res/bench_inference_dipper_b1_pallas.json
part 60 $inf --conv-impl matmul --out $res/bench_inference_dipper_b1_matmul.json
part 120 python experiments/bench_unet_step.py --paths 4 --horizons 32,64,128 --impls pallas \
  --pallas-variants 4:2048:2:8:1:256,4:2048:2:4 --reps 5 --out $res/unet_step_split_rules.json
