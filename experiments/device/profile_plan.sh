#!/usr/bin/env bash
# Where batch planning's time goes, and the throughput it gives (<= 4 minutes):
#   bash experiments/device/profile_plan.sh OUTDIR
# Parts, each under its own limit:
#   1. experiments/profile_plan.py on checkpoints/dipper_wave_fast100 at batch TB (default
#      4,096), DDIM-2: the scoring masks, the guidance's cost maps, the encoder with and without
#      its wavefront, the wavefront alone, the whole plan guided and unguided;
#   2. bench_quality.py: its held-out success and plans/s at batch TB, DDIM-2, its guidance.
# Results in OUTDIR/results.tgz. SCALE (default 1) scales every time limit; N (default 200) the
# held-out problems.
source "$(dirname "$0")/_bench_common.sh"
n=${N:-200}; tb=${TB:-4096}
F=checkpoints/dipper_wave_fast100
part $(t 100) python experiments/profile_plan.py --checkpoint $F --batch $tb --steps 2 --n $n \
  --reps 5 --out $res/profile_fast100.json
part $(t 100) python experiments/bench_quality.py --n $n --methods ddim2 --throughput-batch $tb \
  --checkpoint $F --out $res/tp_fast100.json
echo "== done at ${SECONDS}s"
