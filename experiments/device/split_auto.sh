#!/usr/bin/env bash
# Session 11's defaults on the card: the 1-env DiPPeST frame with "auto" now picking the fused
# step (split convolutions, fused.SPLIT_K = 8) against GEMMs, in float32 and bfloat16, and with
# more of it in CUDA graphs; one U-Net step per split rule at the buckets' horizons; the
# paper-size network's batch-1 plan with the fused step against GEMMs (~8-9 minutes; a cut call
# keeps what it finished):
#   bash experiments/device/split_auto.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
one="python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 --reps 20 --budget 50"
part 75 $one --out $res/bench_local_1env_auto.json
part 75 $one --conv-impl matmul --out $res/bench_local_1env_matmul.json
part 75 $one --dtype bfloat16 --out $res/bench_local_1env_auto_bf16.json
part 170 python experiments/bench_unet_step.py --paths 4 --horizons 32,64,128 --impls matmul,pallas \
  --pallas-variants 4:2048:2:8:1:256,4:2048:2:8:1:64,4:2048:2:4 --reps 5 \
  --out $res/unet_step_split_rules.json
part 45 python experiments/bench_unet_step.py --paths 4 --horizons 32,64,128 --impls pallas \
  --dtype bfloat16 --reps 5 --out $res/unet_step_bf16.json
XLA_FLAGS="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL --xla_gpu_graph_min_graph_size=1" \
  part 75 $one --out $res/bench_local_1env_auto_cmdbuf.json
inf="python experiments/bench_inference.py --framework jax --budget 40"
inf="$inf --cases dipper:ddpm100:float32:1,dipper:ddim10:float32:1"
part 60 $inf --conv-impl pallas --out $res/bench_inference_dipper_b1_pallas.json
part 60 $inf --conv-impl matmul --out $res/bench_inference_dipper_b1_matmul.json
