#!/usr/bin/env bash
# The closed loop with DiPPeST in it (dippest_jax.sim.planned), written in S13 and not yet run on
# a GPU: rollouts of 10 frames x 5 control steps for 1 to 4096 environments, DDIM-10, then
# 1,024 environments with DDPM-100 (~5 minutes; a cut call keeps what it finished):
#   bash experiments/device/planned_loop.sh OUTDIR
source "$(dirname "$0")/_bench_common.sh"
part 240 python experiments/bench_planned.py --envs 1,64,1024,4096 --out $res/bench_planned.json
part 120 python experiments/bench_planned.py --envs 1024 --scheduler ddpm --steps 100 \
  --out $res/bench_planned_ddpm100.json
