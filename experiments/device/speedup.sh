#!/usr/bin/env bash
# The speed-up kit's two targets (<= 9 minutes): plans/s at batch 4,096 and the
# one-environment DiPPeST frame at few denoising steps, each beside its held-out success:
#   bash experiments/device/speedup.sh OUTDIR
# Parts, each under its own limit:
#   1. bench_quality.py on checkpoints/dipper_wave_fast without guidance (DiPPeST's local
#      frames sample so), DDIM-2, -5 and -10: success at 1 and 8 samples, latency at batch 1,
#      plans/s at batch 4,096;
#   2. the same on checkpoints/dipper_wave, DDIM-2 and -10;
#   3. bench_local.py: dipper_wave_fast's one-environment frame (unguided) at DDIM-2 and -5;
#   4. the DDIM-10 and DDIM-5 frames with XLA's command buffers taking loops and conditionals.
# Results in OUTDIR/results.tgz. SCALE (default 1) scales every time limit; N (default 200) the
# held-out problems.
source "$(dirname "$0")/_bench_common.sh"
n=${N:-200}; tb=${TB:-4096}
CMDBUF="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
fast=checkpoints/dipper_wave_fast
Q="python experiments/bench_quality.py --guidance off --n $n --throughput-batch $tb"
part $(t 150) $Q --checkpoint $fast --methods ddim2,ddim5,ddim10 --out $res/quality_fast_off.json
part $(t 130) $Q --checkpoint checkpoints/dipper_wave --methods ddim2,ddim10 \
  --out $res/quality_wave_off.json
L="python experiments/bench_local.py --envs 1 --checkpoint $fast --reps 20 --guidance 0"
part $(t 80) $L --schedulers ddim2,ddim5 --budget $(t 40) --out $res/frame_fast_few.json
part $(t 70) env XLA_FLAGS="$CMDBUF" $L --schedulers ddim5,ddim10 --budget $(t 30) \
  --out $res/frame_fast_cmdbuf.json
echo "== done at ${SECONDS}s"
