#!/usr/bin/env bash
# Session 11's defaults on the card, the 1-env DiPPeST frame: "auto" now picking the fused step
# (split convolutions, fused.SPLIT_K = 8) with its parts' breakdown, against GEMMs; with more of
# it in CUDA graphs; with the update in a kernel of its own (fused.FUSED_TAIL), alone and with
# CUDA graphs; in bf16; then a kernel profile of the default frame (~8-9 minutes; a cut call
# keeps what it finished; split_steps.sh times the parts):
#   bash experiments/device/split_auto.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
one="python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 --reps 20 --budget 50"
graphs="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL --xla_gpu_graph_min_graph_size=1"
part 90 $one --breakdown --out $res/bench_local_1env_auto.json
part 75 $one --conv-impl matmul --out $res/bench_local_1env_matmul.json
XLA_FLAGS="$graphs" part 75 $one --out $res/bench_local_1env_auto_cmdbuf.json
part 75 $one --fused-tail --out $res/bench_local_1env_auto_tail.json
XLA_FLAGS="$graphs" part 75 $one --fused-tail --out $res/bench_local_1env_auto_tail_cmdbuf.json
part 75 $one --dtype bfloat16 --out $res/bench_local_1env_auto_bf16.json
part 60 python experiments/profile_inference.py --frame --scheduler ddim10 --calls 5 --top 40 \
  --out $res/profile_frame_ddim10_auto.json
