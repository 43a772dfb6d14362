#!/usr/bin/env bash
# Batch throughput with the inputs on the device (<= 7.5 minutes):
#   bash experiments/device/throughput.sh OUTDIR
# the speed-up kit's target (<= 10 us a map at batch >= 4,096 with >= 95 % held-out success at 1
# sample) and the new default's batch-1,024 throughput beside the paper design's. Parts, each
# under its own limit (bench_quality.py; each checkpoint with its recorded guidance):
#   1. checkpoints/dipper_wave_fast100 (the one-level network on 100 px maps, 16 band steps),
#      DDIM-2, plans/s at batch TB (default 4,096);
#   2. the same in bfloat16;
#   3. the same at batch 4 x TB;
#   4. checkpoints/dipper_wave (the default), DDIM-10, batch 1,024;
#   5. checkpoints/dipper_bw (the paper design), DDIM-10, batch 1,024.
# Results in OUTDIR/results.tgz. SCALE (default 1) scales every time limit; N (default 200) the
# held-out problems.
source "$(dirname "$0")/_bench_common.sh"
n=${N:-200}; tb=${TB:-4096}
Q="python experiments/bench_quality.py --n $n"
F=checkpoints/dipper_wave_fast100
part $(t 80) $Q --methods ddim2 --throughput-batch $tb --checkpoint $F --out $res/tp_fast100.json
part $(t 70) $Q --methods ddim2 --throughput-batch $tb --checkpoint $F --dtype bfloat16 \
  --out $res/tp_fast100_bf16.json
part $(t 80) $Q --methods ddim2 --throughput-batch $((4 * tb)) --checkpoint $F \
  --out $res/tp_fast100_4x.json
part $(t 110) $Q --methods ddim10 --checkpoint checkpoints/dipper_wave --out $res/tp_wave_ddim10.json
part $(t 70) $Q --methods ddim10 --checkpoint checkpoints/dipper_bw --out $res/tp_bw_ddim10.json
echo "== done at ${SECONDS}s"
