#!/usr/bin/env bash
# The sampler's speed knobs and the kernel-level profile at batch 1 (~8 minutes;
# KNOBS_SHORT=1 skips the FiLM-in-loop part, ~7 minutes):
#   bash experiments/device/bench_knobs.sh OUTDIR
# The sampler's GPU default is conv_impl="auto" = GEMM convolutions ("matmul"); "xla" is XLA's
# (cuDNN) convolution.
source "$(dirname "$0")/_bench_common.sh"
B=experiments/bench_inference.py
C=dipper:ddpm100:float32:1,dipper:ddim10:float32:1
part 60 python $B --framework jax --conv-impl xla --cases $C --out $res/bench_inference_jax_xla.json
[ "${KNOBS_SHORT:-0}" = 1 ] ||
  part 60 python $B --framework jax --cases $C --no-hoist-film --out $res/bench_inference_jax_filmloop.json
part 100 python $B --framework jax \
  --cases $C,dipper:ddim10:float32:1024,dipper:ddpm100:bfloat16:1 \
  --out $res/bench_inference_jax_default.json
# two unmeasured kernel-count knobs (off by default): GEMM upsampling, one-pass GroupNorm
part 90 python $B --framework jax --cases $C --upsample-impl matmul \
  --out $res/bench_inference_jax_upsample.json
part 90 python $B --framework jax --cases $C --fast-norm --out $res/bench_inference_jax_fastnorm.json
part 90 python $B --framework jax --cases $C --fast-norm --upsample-impl matmul \
  --out $res/bench_inference_jax_both.json
# XLA's command buffers (CUDA graphs) off: how much of the batch-1 time is kernel launches
part 45 env XLA_FLAGS=--xla_gpu_enable_command_buffer= python $B --framework jax \
  --cases dipper:ddpm100:float32:1 --out $res/bench_inference_jax_nocmdbuf.json
part 60 python experiments/profile_inference.py --calls 2 --out $res/profile_ddpm100_b1.json
part 60 python experiments/profile_inference.py --calls 2 --conv-impl xla \
  --out $res/profile_ddpm100_b1_xla.json
