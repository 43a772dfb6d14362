#!/usr/bin/env bash
# Every GPU benchmark of docs/benchmarks.md in one device call (at most ~9.5 minutes on one H100):
#   bash experiments/device/bench_all.sh OUTDIR
# Each part has its own time limit so one slow part cannot starve the rest; results (JSON, the
# profile tables and the log) end up in OUTDIR/results.tgz.
set -u
out=${1:?usage: bench_all.sh OUTDIR}
res=/tmp/bench_results
mkdir -p "$res"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
python -c "import jax, flax, torch; print('jax', jax.__version__, 'flax', flax.__version__, 'torch', torch.__version__)"
part() {
  local limit=$1; shift; echo "== $* (limit ${limit}s)"; timeout "$limit" "$@"; echo "== rc $?"
  tar czf "$out/results.tgz" -C "$res" .  # after every part, so a cut run still brings results
}
B=experiments/bench_inference.py
# 1. JAX sampler, default knobs (FiLM hoisted, cuDNN convolutions): the targets first
part 180 python $B --framework jax --budget 130 --out $res/bench_inference_jax.json
# 2. the speed knobs at the target cases
part 40 python $B --framework jax --no-hoist-film --out $res/bench_inference_jax_filmloop.json \
  --cases dipper:ddpm100:float32:1,dipper:ddim10:float32:1
part 50 python $B --framework jax --conv-impl matmul --out $res/bench_inference_jax_matmul.json \
  --cases dipper:ddpm100:float32:1,dipper:ddim10:float32:1,dipper:ddim10:float32:1024,dipper:ddpm100:bfloat16:1
# 3. torch eager and torch.compile, same network and weights
part 100 python $B --framework torch --configs dipper --budget 70 --out $res/bench_inference_torch.json
# 4. kernel-level profile of the batch-1 DDPM-100 call
part 25 python experiments/profile_inference.py --out $res/profile_ddpm100_b1.json
part 25 python experiments/profile_inference.py --conv-impl matmul --out $res/profile_ddpm100_b1_matmul.json
# 5. DiPPeST frame
part 100 python experiments/bench_local.py --budget 60 --out $res/bench_local.json
# 6. kinematic world + camera
part 50 python experiments/bench_env.py --out $res/bench_env.json
ls -la "$res"
