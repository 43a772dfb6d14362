#!/usr/bin/env bash
# S12's second call: the fused step's variants against GEMMs through the whole sampler
# on the card (experiments/check_fused_gpu.py: max path difference, T = 64, DDIM-10 and
# DDPM-100), then the 1-env frame with today's defaults against the same with the update in a
# kernel of its own (fused.FUSED_TAIL), same run (~4-5 minutes; a cut call keeps what it
# finished):
# (S12's run 2 ran it when FUSED_TAIL was off by default and set by --fused-tail; the
# flags here give the same rows with today's default on.)
#   bash experiments/device/tail_check.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
one="python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 --reps 20 --budget 50"
part 120 python experiments/check_fused_gpu.py --horizons 64 --out $res/check_fused_gpu.json
part 75 $one --no-fused-tail --out $res/bench_local_1env_auto2.json
part 75 $one --out $res/bench_local_1env_auto2_tail.json
