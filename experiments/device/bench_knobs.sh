#!/usr/bin/env bash
# The sampler's speed knobs and the kernel-level profile at batch 1 (~5 minutes):
#   bash experiments/device/bench_knobs.sh OUTDIR
set -u
out=${1:?usage: bench_knobs.sh OUTDIR}
res=/tmp/bench_results
mkdir -p "$res"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
nvidia-smi --query-gpu=name --format=csv,noheader
part() {
  local limit=$1; shift; echo "== $* (limit ${limit}s)"; timeout "$limit" "$@"; echo "== rc $?"
  tar czf "$out/results.tgz" -C "$res" .
}
B=experiments/bench_inference.py
C=dipper:ddpm100:float32:1,dipper:ddim10:float32:1
part 60 python $B --framework jax --cases $C --out $res/bench_inference_jax_default.json
part 60 python $B --framework jax --cases $C --no-hoist-film --out $res/bench_inference_jax_filmloop.json
part 90 python $B --framework jax --cases $C,dipper:ddim10:float32:1024 --conv-impl matmul \
  --out $res/bench_inference_jax_matmul.json
part 60 python experiments/profile_inference.py --calls 2 --out $res/profile_ddpm100_b1.json
part 60 python experiments/profile_inference.py --calls 2 --conv-impl matmul \
  --out $res/profile_ddpm100_b1_matmul.json
