#!/usr/bin/env bash
# The DiPPeST frame and world tables of docs/benchmarks.md still open on an H100, most wanted
# first (~8 minutes; a cut call keeps the parts it finished):
#   bash experiments/device/bench_rest.sh OUTDIR     (carry [".whl"] for the policy-mode part)
# 1-2: the 1,024-env target with the size-aware default (cuDNN convolutions at that size) in
#      bf16 and float32, with the GEMM path in the same run for the A/B;
# 3: DDPM-100 for batches; 4: "own" buckets at 64 / 1024 envs; 5: the world tables.
source "$(dirname "$0")/_bench_common.sh"
part 100 python experiments/bench_local.py --envs 1024,4096 --schedulers ddim10 --reps 5 \
  --batch-horizon max --dtype bfloat16 --budget 60 --out $res/bench_local_max_bf16.json
part 100 python experiments/bench_local.py --envs 1024 --schedulers ddim10 --reps 5 \
  --batch-horizon max --budget 50 --out $res/bench_local_max_f32.json
part 90 python experiments/bench_local.py --envs 1024 --schedulers ddim10 --reps 5 \
  --batch-horizon max --conv-impl matmul --budget 50 --out $res/bench_local_max_f32_matmul.json
part 120 python experiments/bench_local.py --envs 64,1024 --schedulers ddpm100 --reps 3 \
  --batch-horizon max --budget 80 --out $res/bench_local_ddpm100_max.json
part 120 python experiments/bench_local.py --envs 64,1024 --schedulers ddim10 --reps 5 \
  --budget 80 --out $res/bench_local_ddim10_own.json
if [ -d .whl ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site \
    .whl/*.whl && export PYTHONPATH=$PYTHONPATH:/tmp/site
  modes=kinematic,policy
else
  modes=kinematic
fi
part 120 python experiments/bench_env.py --modes $modes --envs 1024,4096,8192 \
  --res 100x100,160x120,320x240 --reps 5 --out $res/bench_env.json
