#!/usr/bin/env bash
# A short last call (~3 minutes): the 1024-env DiPPeST frame, the batch-1 profile and torch at
# batch 1024 DDIM-10.   bash experiments/device/bench_last.sh OUTDIR
set -u
out=${1:?usage: bench_last.sh OUTDIR}
res=/tmp/bench_results
mkdir -p "$res"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
part() {
  local limit=$1; shift; echo "== $* (limit ${limit}s)"; timeout "$limit" "$@"; echo "== rc $?"
  tar czf "$out/results.tgz" -C "$res" .
}
part 75 python experiments/bench_local.py --envs 1024 --schedulers ddim10 --reps 3 \
  --out $res/bench_local_1024.json
part 50 python experiments/profile_inference.py --calls 2 --out $res/profile_ddpm100_b1.json
part 40 python experiments/bench_inference.py --framework torch --cases dipper:ddim10:float32:1024 \
  --torch-modes eager --budget 20 --out $res/bench_inference_torch_ddim1024.json
