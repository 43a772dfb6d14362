#!/usr/bin/env bash
# The DiPPeR inference table of docs/benchmarks.md in one GPU run (at most ~9 minutes):
#   bash experiments/device/bench_inference.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
python -c "import jax, flax, torch; print('jax', jax.__version__, 'flax', flax.__version__, 'torch', torch.__version__)"
B=experiments/bench_inference.py
# JAX sampler, default knobs (FiLM hoisted, cuDNN convolutions): the targets first
part 330 python $B --framework jax --budget 280 --out $res/bench_inference_jax.json
# torch eager and torch.compile, same network and weights
part 200 python $B --framework torch --configs dipper --budget 160 --out $res/bench_inference_torch.json
