#!/usr/bin/env bash
# Session 10's last call: the 1-env DiPPeST frame (DDIM-10 and DDPM-100) with the defaults (GEMM
# convolutions) against the fused Pallas step with its new launch defaults (4 warps, 2,048-element
# chunks, 2 stages), same machine (~2.5 minutes):   bash experiments/device/ab_frame_conv.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
one="python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 --reps 20 --budget 50"
part 75 $one --out $res/bench_local_1env_defaults_ab.json
part 75 $one --conv-impl pallas --out $res/bench_local_1env_pallas_ab.json
