#!/usr/bin/env bash
# S10's third call: kernel profiles of the 1-env DiPPeST frame with the new defaults
# (Pallas tracker, the encoder's GEMM convolutions) and with the fused Pallas step; the 1-env
# frame table with the new defaults; more fused-step launch variants, at T = 32 and 128
# (~4 minutes; a cut call keeps the parts it finished):
#   bash experiments/device/profile_frame.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
prof="python experiments/profile_inference.py --frame --scheduler ddim10 --calls 5 --top 25"
part 50 $prof --out $res/profile_frame_ddim10.json
part 50 $prof --conv-impl pallas --out $res/profile_frame_ddim10_pallas.json
part 80 python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 --reps 20 \
  --breakdown --budget 45 --out $res/bench_local_1env_defaults.json
part 80 python experiments/bench_unet_step.py --paths 4 --horizons 32,128 --impls matmul,pallas \
  --pallas-variants 4:2048:2,4:1024:2,4:4096 --reps 5 --out $res/unet_step_variants2.json
