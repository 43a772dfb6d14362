#!/usr/bin/env bash
# The map-reading local design's speed on one GPU (<= 9.5 minutes): the one-environment DiPPeST
# frame (fused step, then GEMM convolutions) beside the shipped dipper_fast, and global
# planning throughput at batch 1 and 1,024 beside the shipped size ("small"):
#   bash experiments/device/bench_local_model.sh OUTDIR [CHECKPOINT]
# CHECKPOINT: a checkpoint of the local design (default: an untrained one of
# experiments/configs/dipper_local.json's model, written first: the timings depend on the
# shapes, not the weights). Results in OUTDIR/results.tgz. SCALE (default 1) scales every
# part's time limit and budget (a CPU smoke test: SCALE=0.5).
source "$(dirname "$0")/_bench_common.sh"
ck=${2:-}
sc=${SCALE:-1}
t() { python -c "print(int($1 * $sc))"; }
if [ -z "$ck" ]; then
  ck=/tmp/local_untrained
  python - <<'PY'
import json

import jax

from dippest_jax import model as M
from dippest_jax.io import checkpoint
from dippest_jax.training.train import TrainConfig

tc = TrainConfig.from_dict(json.load(open("experiments/configs/dipper_local.json")))
cfg = tc.model_config()
meta = {"train_config": tc.to_dict(), "note": "untrained: for timing only"}
checkpoint.save("/tmp/local_untrained", cfg, M.init_params(cfg, jax.random.key(0)), metadata=meta)
print("untrained local design in /tmp/local_untrained")
PY
fi
L=experiments/bench_local.py
part $(t 170) python $L --envs 1 --schedulers ddim10,ddpm100 --checkpoint $ck --reps 20 \
  --budget $(t 120) --breakdown --out $res/bench_local_1env_local_auto.json
part $(t 100) python $L --envs 1 --schedulers ddim10 --checkpoint $ck --reps 20 --conv matmul \
  --budget $(t 60) --out $res/bench_local_1env_local_matmul.json
part $(t 90) python $L --envs 1 --schedulers ddim10 --checkpoint checkpoints/dipper_fast --reps 20 \
  --budget $(t 50) --out $res/bench_local_1env_fast.json
part $(t 170) python experiments/bench_inference.py --framework jax --configs small,local \
  --cases small:ddim10:float32:1,local:ddim10:float32:1,small:ddim10:float32:1024,local:ddim10:float32:1024,local:ddpm100:float32:1 \
  --budget $(t 120) --out $res/bench_inference_local.json
echo "== done at ${SECONDS}s"
