#!/usr/bin/env bash
# A map-reading checkpoint's speed on one GPU (<= 9.5 minutes), with the guidance it records:
#   bash experiments/device/bench_local_model.sh OUTDIR [CHECKPOINT] [OLD]
# CHECKPOINT (default checkpoints/dipper_wave) and OLD (default checkpoints/dipper_bw, the
# paper design it replaced as the default). Parts, each under its own limit:
#   1. the one-environment DiPPeST frame (bench_local.py, DDIM-10) without guidance (DiPPeST's
#      default), its parts timed alone (--breakdown); the same with XLA's command buffers
#      (CUDA graphs) taking loops and conditionals too (CMDBUF); with the wavefront's every
#      sweep (--wave-check 0, no early stop);
#   2. the frame with the checkpoint's recorded guidance (less its route noise and route start,
#      which are for global plans); with the band steps in one Pallas kernel a path
#      (--band-impl pallas); and that with CMDBUF;
#   3. bench_descend.py: the guidance's band steps alone, the library's loop against the
#      unrolled loop and the Pallas kernel, each checked against the library's paths;
#   4. bench_quality.py on CHECKPOINT: the held-out success (1 and 8 samples), latency at
#      batch 1 and plans/s at batch 1,024 of the denoising methods METHODS (default
#      ddim2,ddim10; "all" of bench_quality.py's: METHODS=ddpm100,ddim2,...), with its guidance
#      (all of it), the band steps as BAND (default auto: the library's choice) computes them;
#   5. bench_quality.py on OLD, DDIM-10 only: the same figures for the planner it replaces;
#   6. (FULL=1) DDPM-100 frames, GEMM convolutions, the band steps one at a time, dipper_fast.
# Results in OUTDIR/results.tgz. SCALE (default 1) scales every part's time limit and budget
# (a CPU smoke test: SCALE=0.5); N (default 200) the held-out problems of parts 4 and 5.
source "$(dirname "$0")/_bench_common.sh"
ck=${2:-checkpoints/dipper_wave}; old=${3:-checkpoints/dipper_bw}
n=${N:-200}; band=${BAND:-auto}; methods=${METHODS:-ddim2,ddim10}
# XLA's command buffers (CUDA graphs) with loops and conditionals in them too
CMDBUF="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
L=experiments/bench_local.py
F="--envs 1 --schedulers ddim10 --checkpoint $ck --reps 20"
part $(t 80) python $L $F --guidance 0 --budget $(t 40) --breakdown \
  --out $res/bench_local_1env_unguided.json
part $(t 50) env XLA_FLAGS="$CMDBUF" python $L $F --guidance 0 --budget $(t 25) \
  --out $res/bench_local_1env_unguided_cmdbuf.json
part $(t 50) python $L $F --guidance 0 --wave-check 0 --budget $(t 25) \
  --out $res/bench_local_1env_unguided_wave0.json
part $(t 60) python $L $F --guidance recorded --budget $(t 30) \
  --out $res/bench_local_1env_guided.json
part $(t 60) python $L $F --guidance recorded --band-impl pallas --budget $(t 30) \
  --out $res/bench_local_1env_guided_pallas.json
part $(t 60) env XLA_FLAGS="$CMDBUF" python $L $F --guidance recorded --band-impl pallas \
  --budget $(t 30) --out $res/bench_local_1env_guided_pallas_cmdbuf.json
part $(t 70) python experiments/bench_descend.py --batches 4,4096 --unrolls 16 --reps 20 \
  --out $res/bench_descend.json
part $(t 120) python experiments/bench_quality.py --checkpoint $ck --n $n --band-impl $band \
  --methods $methods --out $res/bench_quality_new.json
part $(t 60) python experiments/bench_quality.py --checkpoint $old --n $n --methods ddim10 \
  --band-impl $band --out $res/bench_quality_old.json
[ "${FULL:-0}" = 1 ] || { echo "== done at ${SECONDS}s"; exit 0; }
part $(t 90) python $L --envs 1 --schedulers ddpm100 --checkpoint $ck --reps 20 \
  --guidance recorded --budget $(t 60) --out $res/bench_local_1env_guided_ddpm100.json
part $(t 60) python $L $F --guidance recorded --conv matmul --budget $(t 40) \
  --out $res/bench_local_1env_guided_matmul.json
part $(t 60) python $L $F --guidance recorded --band-unroll 1 --budget $(t 40) \
  --out $res/bench_local_1env_guided_unroll1.json
part $(t 50) python $L --envs 1 --schedulers ddim10 --checkpoint checkpoints/dipper_fast --reps 20 \
  --budget $(t 30) --out $res/bench_local_1env_fast.json
echo "== done at ${SECONDS}s"
