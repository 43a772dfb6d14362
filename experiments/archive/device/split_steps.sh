#!/usr/bin/env bash
# S11's fused step alone (written in S12, when SPLIT_MIN_TERMS was 1,024;
# S13 ran its parts in persist_probe.sh and made 256 the default): one U-Net step per split rule
# at the buckets' horizons (the
# default SPLIT_K = 8 with SPLIT_MIN_TERMS 1,024, then lowered so that the 128- and 64-channel
# levels split too, and SPLIT_K = 4), in float32 and bf16; then the paper-size network's
# batch-1 plan with the fused step against GEMMs (~5 minutes; a cut call keeps what it finished):
#   bash experiments/device/split_steps.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
part 170 python experiments/bench_unet_step.py --paths 4 --horizons 32,64,128 --impls matmul,pallas \
  --pallas-variants 4:2048:2:8:1:256,4:2048:2:8:1:64,4:2048:2:4,4:2048:2:8:1:1024:1 --reps 5 \
  --out $res/unet_step_split_rules.json
part 45 python experiments/bench_unet_step.py --paths 4 --horizons 32,64,128 --impls pallas \
  --dtype bfloat16 --reps 5 --out $res/unet_step_bf16.json
inf="python experiments/bench_inference.py --framework jax --budget 40"
inf="$inf --cases dipper:ddpm100:float32:1,dipper:ddim10:float32:1"
part 60 $inf --conv-impl pallas --out $res/bench_inference_dipper_b1_pallas.json
part 60 $inf --conv-impl matmul --out $res/bench_inference_dipper_b1_matmul.json
