#!/usr/bin/env bash
# The shortest GPU run that answers "does one level of 64 channels meet the 1-env targets?"
# (~2 minutes): the 1-env frame (DDIM-10, DDPM-100) with a random checkpoint of
# experiments/configs/dipper_fast_64.json's network (the frame samples its R + 1 candidates at
# once, so its time does not depend on the weights' values; fast_nets.sh does this and more):
#   bash experiments/device/fast_frame.sh OUTDIR [BUDGET_S]
source "$(dirname "$0")/_bench_common.sh"
budget=${2:-40}
python - <<'PY'
import json
import jax
from dippest_jax.io import checkpoint
from dippest_jax.model import init_params
from dippest_jax.training.train import TrainConfig
tc = TrainConfig.from_dict(json.load(open("experiments/configs/dipper_fast_64.json")))
cfg = tc.model_config()
params = jax.jit(lambda: init_params(cfg, jax.random.key(0)))()
checkpoint.save("/tmp/rand_fast_64", cfg, params, "float16")
PY
part $((budget + 50)) python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 \
  --reps 20 --budget "$budget" --checkpoint /tmp/rand_fast_64 \
  --out $res/bench_local_1env_rand_fast_64.json
