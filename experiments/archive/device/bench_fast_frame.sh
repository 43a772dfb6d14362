#!/usr/bin/env bash
# The one-environment DiPPeST frame with the speed knobs of S10 (the Pallas LK
# tracker, the fused Pallas denoising step, the encoder's GEMM convolutions), the fused step's
# launch variants, and the 1,024-env bf16 frame with and without the Pallas tracker (~5-6
# minutes; a cut call keeps the parts it finished):
#   bash experiments/device/bench_fast_frame.sh OUTDIR
# (S10's first call ran the default 1-env frame and the default 1,024-env bf16 frame.)
source "$(dirname "$0")/_bench_common.sh"
one="python experiments/bench_local.py --envs 1 --reps 20 --breakdown"
fast="--lk-impl pallas --conv-impl pallas"
part 70 $one --schedulers ddim10 $fast --budget 35 --out $res/bench_local_1env_fast.json
part 70 $one --schedulers ddim10 $fast --encoder-conv-impl matmul --budget 35 \
  --out $res/bench_local_1env_fast_encmm.json
part 80 $one --schedulers ddpm100 $fast --budget 40 --out $res/bench_local_1env_fast_ddpm.json
part 90 python experiments/bench_unet_step.py --paths 4 --horizons 32 --impls matmul,pallas \
  --pallas-variants 4:8192:2,8:8192,2:4096,4:2048:2,4:4096 --reps 5 \
  --out $res/unet_step_variants.json
part 100 python experiments/bench_local.py --envs 1024 --schedulers ddim10 --reps 5 \
  --batch-horizon max --dtype bfloat16 --lk-impl pallas --budget 40 \
  --out $res/bench_local_max_bf16_lkpallas.json
