#!/usr/bin/env bash
# How fast could a shallower DiPPeR U-Net make the one-environment frame? One U-Net step of 4
# paths at T = 64 (the 1-env frame's bucket) for randomly initialised networks (a step's time
# does not depend on the weights' values): the shipped three levels as the same machine's
# baseline, then one level of 64 / 128 / 256 channels with kernels of 5 or 9; then the 1-env
# frame (DDIM-10, DDPM-100) with random checkpoints of one level of 64 channels, kernel 5 and 9
# (the frame samples its R + 1 candidates at once, so its time does not depend on the weights
# either) (~4 minutes; S15 ran an earlier version: five networks, cut by its 75 s
# after two):
#   bash experiments/device/fast_nets.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
part 150 python experiments/bench_unet_step.py --paths 4 --horizons 64 --impls pallas \
  --reps 5 --networks "64,128,256;64;64/k9;128;128/k9;256" --out $res/unet_step_nets.json
python - <<'PY'
import jax
from dippest_jax.io import checkpoint
from dippest_jax.model import init_params
from dippest_jax.model.config import make_config
for k in (5, 9):
    cfg = make_config(width=32, down_dims=(64,), kernel_size=k, step_embed_dim=64)
    params = jax.jit(lambda: init_params(cfg, jax.random.key(0)))()
    checkpoint.save(f"/tmp/rand_64k{k}", cfg, params, "float16")
PY
for k in 5 9; do
  part 60 python experiments/bench_local.py --envs 1 --schedulers ddim10,ddpm100 --reps 20 \
    --budget 40 --checkpoint /tmp/rand_64k$k --out $res/bench_local_1env_rand_64k$k.json
done
