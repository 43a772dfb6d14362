#!/usr/bin/env bash
# S11's and 12's fused-step knobs on the card: one U-Net step at the 1-env frame's
# bucket (T = 64) with split blocks as two kernels and as one (fused.SPLIT_FUSE, launch field 7;
# its max |diff| against GEMMs is the on-card check), then the 1-env DiPPeST frame: "auto" (the
# fused step, split) with its parts' breakdown, against GEMMs; with SPLIT_FUSE; with SPLIT_FUSE
# and the update in a kernel of its own (fused.FUSED_TAIL); the same with more of it in CUDA
# graphs; then a kernel profile of the default frame (~8-9 minutes; a cut call keeps what it
# finished; split_steps.sh times the parts):
# (S12's run 1 ran it when FUSED_TAIL was off by default and set by --fused-tail; the
# flags here give the same rows with today's default on.)
#   bash experiments/device/split_auto.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
one="python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 --reps 20 --budget 50"
graphs="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL --xla_gpu_graph_min_graph_size=1"
fuse="4:2048:2:8:1:1024:1"
part 60 python experiments/bench_unet_step.py --paths 4 --horizons 64 --impls matmul,pallas \
  --pallas-variants $fuse --reps 5 --out $res/unet_step_fuse.json
part 90 $one --breakdown --no-fused-tail --out $res/bench_local_1env_auto.json
part 75 $one --conv-impl matmul --out $res/bench_local_1env_matmul.json
part 75 $one --fused-launch $fuse --no-fused-tail --out $res/bench_local_1env_fuse.json
part 75 $one --fused-launch $fuse --out $res/bench_local_1env_fuse_tail.json
XLA_FLAGS="$graphs" part 75 $one --fused-launch $fuse \
  --out $res/bench_local_1env_fuse_tail_cmdbuf.json
part 60 python experiments/profile_inference.py --frame --scheduler ddim10 --calls 5 --top 40 \
  --out $res/profile_frame_ddim10_auto.json
