#!/usr/bin/env bash
# A map-reading checkpoint's speed on one GPU (<= 9.5 minutes), with the guidance it records:
#   bash experiments/device/bench_local_model.sh OUTDIR [CHECKPOINT] [OLD]
# CHECKPOINT (default checkpoints/dipper_wave) and OLD (default checkpoints/dipper_bw, the
# paper design it replaced as the default). Parts, each under its own limit:
#   1. the one-environment DiPPeST frame (bench_local.py, DDIM-10 and DDPM-100) with the
#      checkpoint's recorded guidance (less its route noise and route start, which are for
#      global plans), its parts timed alone (--breakdown);
#   2. the same frame without guidance (the network alone), with GEMM convolutions, and with the
#      band steps one at a time (--band-unroll 1; a GPU's default unrolls 16, exec.AUTO_BAND_UNROLL);
#   3. the shipped dipper_fast frame, the figure the local planner is tuned with;
#   4. bench_quality.py on CHECKPOINT: every denoising method's held-out success (1 and 8
#      samples), latency at batch 1 and plans/s at batch 1,024, with its guidance (all of it);
#   5. bench_quality.py on OLD, DDIM-10 only: the same figures for the planner it replaces;
#   6. bench_descend.py: the guidance's band steps alone, the library's loop against unrolled
#      and one-gather forms (what bounds the guided frame: 33.6 ms of 34.6 on an H200).
# Results in OUTDIR/results.tgz. SCALE (default 1) scales every part's time limit and budget
# (a CPU smoke test: SCALE=0.5); N (default 200) the held-out problems of parts 4 and 5.
# FRAME_ONLY=1: parts 1 (DDIM-10 only) and 2 alone, less GEMM convolutions (~3.5 min).
source "$(dirname "$0")/_bench_common.sh"
ck=${2:-checkpoints/dipper_wave}; old=${3:-checkpoints/dipper_bw}
sc=${SCALE:-1}; n=${N:-200}
t() { python -c "print(int($1 * $sc))"; }
L=experiments/bench_local.py
scheds=ddim10,ddpm100; [ "${FRAME_ONLY:-0}" = 1 ] && scheds=ddim10
part $(t 110) python $L --envs 1 --schedulers $scheds --checkpoint $ck --guidance recorded \
  --reps 20 --budget $(t 80) --breakdown --out $res/bench_local_1env_guided.json
part $(t 60) python $L --envs 1 --schedulers ddim10 --checkpoint $ck --guidance 0 --reps 20 \
  --budget $(t 40) --out $res/bench_local_1env_unguided.json
[ "${FRAME_ONLY:-0}" = 1 ] || part $(t 60) python $L --envs 1 --schedulers ddim10 --checkpoint $ck --guidance recorded \
  --conv matmul --reps 20 --budget $(t 40) --out $res/bench_local_1env_guided_matmul.json
part $(t 60) python $L --envs 1 --schedulers ddim10 --checkpoint $ck --guidance recorded \
  --band-unroll 1 --reps 20 --budget $(t 40) --out $res/bench_local_1env_guided_unroll1.json
[ "${FRAME_ONLY:-0}" = 1 ] && { echo "== done at ${SECONDS}s"; exit 0; }
part $(t 50) python $L --envs 1 --schedulers ddim10 --checkpoint checkpoints/dipper_fast --reps 20 \
  --budget $(t 30) --out $res/bench_local_1env_fast.json
part $(t 200) python experiments/bench_quality.py --checkpoint $ck --n $n \
  --out $res/bench_quality_new.json
part $(t 60) python experiments/bench_quality.py --checkpoint $old --n $n --methods ddim10 \
  --out $res/bench_quality_old.json
part $(t 120) python experiments/bench_descend.py --batches 4,4096 --unrolls 4,16,64 --reps 20 \
  --out $res/bench_descend.json
echo "== done at ${SECONDS}s"
