#!/usr/bin/env bash
# Where batch planning's time goes, and the throughput it gives (<= 10 minutes):
#   bash experiments/device/profile_plan.sh OUTDIR
# Parts, each under its own limit:
#   1. experiments/profile_plan.py on checkpoints/dipper_wave_fast100 at batch TB (default
#      4,096), DDIM-2: the scoring masks, the guidance's cost maps, the encoder with and without
#      its wavefront, the wavefront alone (XLA's sweeps; the Pallas kernel at 4-32 warps, with
#      every sweep, with its step costs loaded each sweep, in two lane parts), the whole plan
#      guided and unguided, checked against XLA's (the JSON's checks);
#   2. bench_quality.py: its held-out success and plans/s at batch TB, DDIM-2, its guidance
#      (the GPU default: the Pallas wavefront);
#   3. the same with XLA's wavefront (--wave-impl xla);
#   4. the same at batch 2 TB in bfloat16 (the Pallas wavefront);
#   5. bench_local.py: checkpoints/dipper_wave_fast's one-environment DiPPeST frame (unguided,
#      as DiPPeST samples) at DDIM-5, -6 and -10, with its breakdown.
source "$(dirname "$0")/_bench_common.sh"
n=${N:-200}; tb=${TB:-4096}
F=checkpoints/dipper_wave_fast100
part $(t 150) python experiments/profile_plan.py --checkpoint $F --batch $tb --steps 2 --n $n \
  --reps 5 --out $res/profile_fast100.json
part $(t 100) python experiments/bench_quality.py --n $n --methods ddim2 --throughput-batch $tb \
  --checkpoint $F --out $res/tp_fast100.json
part $(t 100) python experiments/bench_quality.py --n $n --methods ddim2 --throughput-batch $tb \
  --checkpoint $F --wave-impl xla --out $res/tp_fast100_xla.json
part $(t 100) python experiments/bench_quality.py --n $n --methods ddim2 \
  --throughput-batch $((2 * tb)) --dtype bfloat16 --checkpoint $F --out $res/tp_fast100_bf16_2x.json
part $(t 120) python experiments/bench_local.py --envs 1 --checkpoint checkpoints/dipper_wave_fast \
  --reps 20 --guidance 0 --schedulers ddim5,ddim6,ddim10 --breakdown --budget $(t 90) \
  --out $res/frame_fast.json
echo "== done at ${SECONDS}s"
