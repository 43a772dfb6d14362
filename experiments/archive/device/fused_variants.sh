#!/usr/bin/env bash
# The fused step's knobs of S10 (fused.SPLIT_K, fused.PATHS_PER_PROGRAM; what S11's
# run 1 ran, when the default launch was still unsplit: since then "pallas" is SPLIT_K = 8)
# against its default launch, at the DiPPeST buckets' horizons, then the 1-env frame with the GEMM and
# the fused convolutions and with more of it in CUDA graphs, then the 1,024-env float32 frame
# with the Pallas tracker (~6-7 minutes; a cut call keeps the parts it finished):
#   bash experiments/device/fused_variants.sh OUTDIR
# Variants are WARPS:CHUNK_ELEMS:STAGES:SPLIT_K:PATHS_PER_PROGRAM (bench_unet_step.py --help).
source "$(dirname "$0")/_bench_common.sh"
part 150 python experiments/bench_unet_step.py --paths 4 --horizons 32,128 --impls matmul,pallas \
  --pallas-variants 4:2048:2:4,4:2048:2:8,4:2048:2:1:4,4:2048:2:8:4,4:2048:2:8:2 --reps 5 \
  --out $res/unet_step_split.json
one="python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 --reps 20 --budget 50"
part 75 $one --out $res/bench_local_1env_defaults_ab.json
part 75 $one --conv-impl pallas --out $res/bench_local_1env_pallas_ab.json
# the bucket switch's host read (~100 us a frame in S10's profile): with conditionals and
# while loops recorded into CUDA graphs (if XLA takes these flags; a bad flag ends only this part)
XLA_FLAGS="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL --xla_gpu_graph_min_graph_size=1" \
  part 75 $one --out $res/bench_local_1env_cmdbuf.json
part 100 python experiments/bench_local.py --envs 1024 --schedulers ddim10 --reps 5 \
  --batch-horizon max --budget 40 --out $res/bench_local_max_f32_lkpallas.json
