#!/usr/bin/env bash
# The quality-latency table of every denoising method on one GPU (<= 9.5 minutes), and a
# progressive-distillation run of the shipped checkpoint into a 2-step student first when
# DISTILL_S > 0 (its seconds of training, default 0):
#   bash experiments/device/bench_quality.sh OUTDIR [CHECKPOINT]
set -u
out=${1:?outdir}; ck=${2:-checkpoints/dipper_bw}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name --format=csv,noheader
mkdir -p $out
student=()
if [ "${DISTILL_S:-0}" -gt 0 ]; then
  timeout ${DISTILL_S} python experiments/distill_student.py --teacher $ck --out /tmp/student \
    --teacher-steps 16 --student-steps 2 --steps-per-round ${DISTILL_STEPS:-3000} \
    > $out/distill.log 2>&1 && student=(--student /tmp/student)
  tail -n 3 $out/distill.log
fi
timeout $((570 - SECONDS)) python experiments/bench_quality.py --checkpoint $ck "${student[@]}" \
  --n 200 --out $out/bench_quality.json 2>&1 | tee $out/bench_quality.log | tail -n 20
echo "== done at ${SECONDS}s"
