#!/usr/bin/env bash
# The one-environment DiPPeST frame (DDIM-10, unguided: DiPPeST's default) of a map-reading
# checkpoint on its own input size and on a smaller one, and the global planner's batch-1,024
# throughput (<= 9.5 minutes):
#   bash experiments/device/frame_size.sh OUTDIR [CHECKPOINT] [SIZE]
# CHECKPOINT (default checkpoints/dipper_wave) and SIZE (default 50: the side dipper_wave's
# weights were trained at; bench_local.py --net-size, Planner.at_size). Parts, each under its own
# limit:
#   1. the frame at the checkpoint's size, its parts timed alone (--breakdown; the wavefront
#      among them);
#   2. the frame at SIZE, --breakdown;
#   3. the frame at SIZE with XLA's command buffers taking loops and conditionals (CMDBUF);
#   4. (if FAST, default checkpoints/dipper_wave_fast, exists) the frame of FAST, a map-reading
#      network of one U-Net level, --breakdown;
#   5. bench_quality.py on CHECKPOINT, DDIM-10 with its guidance: held-out success at 1 and 8
#      samples, latency at batch 1 and plans/s at batch 1,024 (the band steps as the library
#      runs them by default);
#   6. the same for DDIM-2 with plans/s at batch 4,096 (the speed-up kit's target: <= 10 us a
#      map at batch >= 4,096 with >= 95 % success).
# Results in OUTDIR/results.tgz. SCALE (default 1) scales every time limit (a CPU smoke test:
# SCALE=0.3); N (default 200) the held-out problems of parts 5 and 6.
source "$(dirname "$0")/_bench_common.sh"
ck=${2:-checkpoints/dipper_wave}; size=${3:-50}; n=${N:-200}
CMDBUF="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
L=experiments/bench_local.py
F="--envs 1 --schedulers ddim10 --checkpoint $ck --reps 20 --guidance 0"
part $(t 75) python $L $F --breakdown --budget $(t 35) --out $res/frame_own.json
part $(t 75) python $L $F --net-size $size --breakdown --budget $(t 35) \
  --out $res/frame_$size.json
part $(t 40) env XLA_FLAGS="$CMDBUF" python $L $F --net-size $size --budget $(t 20) \
  --out $res/frame_${size}_cmdbuf.json
fast=${FAST:-checkpoints/dipper_wave_fast}
if [ -d "$fast" ]; then
  part $(t 75) python $L --envs 1 --schedulers ddim10 --checkpoint $fast --reps 20 --guidance 0 \
    --breakdown --budget $(t 35) --out $res/frame_fast.json
fi
part $(t 170) python experiments/bench_quality.py --checkpoint $ck --n $n --methods ddim10 \
  --out $res/bench_quality_ddim10.json
part $(t 110) python experiments/bench_quality.py --checkpoint $ck --n $n --methods ddim2 \
  --throughput-batch 4096 --out $res/bench_quality_ddim2_4096.json
echo "== done at ${SECONDS}s"
