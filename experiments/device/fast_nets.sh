#!/usr/bin/env bash
# Session 14's first call: how fast could a shallower DiPPeR U-Net make the one-environment
# frame? One U-Net step of 4 paths at T = 64 for randomly initialised networks of 1 and 3 levels
# (a step's time does not depend on the weights' values), then the 1-env frame (DDIM-10,
# DDPM-100) with a random checkpoint of the one-level, 256-channel network (the frame samples its
# R + 1 candidates at once, so its time does not depend on them either) (~3 minutes):
#   bash experiments/device/fast_nets.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
part 75 python experiments/bench_unet_step.py --paths 4 --horizons 64 --impls pallas \
  --reps 5 --networks "64,128,256;64;128;256;256/k9" --out $res/unet_step_nets.json
python - <<'PY'
import jax
from dippest_jax import checkpoint
from dippest_jax.model import init_params
from dippest_jax.model.config import make_config
cfg = make_config(width=32, down_dims=(256,), kernel_size=5, step_embed_dim=64)
checkpoint.save("/tmp/rand_256", cfg, init_params(cfg, jax.random.key(0)), "float16")
PY
part 90 python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 --reps 20 \
  --budget 50 --checkpoint /tmp/rand_256 --out $res/bench_local_1env_rand_256.json
