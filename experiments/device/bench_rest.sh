#!/usr/bin/env bash
# The rows that bench_all.sh's budget cut off on the first H100 run (2026-12-13), ~4.5 minutes:
#   bash experiments/device/bench_rest.sh OUTDIR
set -u
out=${1:?usage: bench_rest.sh OUTDIR}
res=/tmp/bench_results
mkdir -p "$res"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
nvidia-smi --query-gpu=name --format=csv,noheader
part() {
  local limit=$1; shift; echo "== $* (limit ${limit}s)"; timeout "$limit" "$@"; echo "== rc $?"
  tar czf "$out/results.tgz" -C "$res" .
}
part 110 python experiments/bench_local.py --envs 1024,4096 --schedulers ddim10 --reps 5 \
  --budget 60 --out $res/bench_local_big.json
part 70 python experiments/bench_local.py --envs 1,64 --schedulers ddpm100 --reps 5 \
  --budget 30 --out $res/bench_local_ddpm.json
part 50 python experiments/profile_inference.py --calls 2 --out $res/profile_ddpm100_b1.json
part 45 python experiments/bench_inference.py --framework torch --cases dipper:ddim10:float32:1024 \
  --budget 30 --out $res/bench_inference_torch_ddim1024.json
part 30 python experiments/bench_env.py --envs 1024 --res 160x120,320x240 --reps 5 \
  --out $res/bench_env_res.json
