#!/usr/bin/env bash
# The DiPPeR inference table of docs/benchmarks.md in one device call (at most ~9 minutes):
#   bash experiments/device/bench_inference.sh OUTDIR
# Each part has its own time limit so one slow part cannot starve the rest; results (JSON) are
# re-packed into OUTDIR/results.tgz after every part, so a cut run still brings what it has.
set -u
out=${1:?usage: bench_inference.sh OUTDIR}
res=/tmp/bench_results
mkdir -p "$res"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
python -c "import jax, flax, torch; print('jax', jax.__version__, 'flax', flax.__version__, 'torch', torch.__version__)"
part() {
  local limit=$1; shift; echo "== $* (limit ${limit}s)"; timeout "$limit" "$@"; echo "== rc $?"
  tar czf "$out/results.tgz" -C "$res" .
}
B=experiments/bench_inference.py
# JAX sampler, default knobs (FiLM hoisted, cuDNN convolutions): the targets first
part 330 python $B --framework jax --budget 280 --out $res/bench_inference_jax.json
# torch eager and torch.compile, same network and weights
part 200 python $B --framework torch --configs dipper --budget 160 --out $res/bench_inference_torch.json
