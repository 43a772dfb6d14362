#!/usr/bin/env bash
# One GPU run (<= 9.5 min) of the local-feature DiPPeR (experiments/configs/dipper_local.json),
# resumable from one run to the next through a compact state (< 16 MiB a file):
#   bash experiments/device/train_local.sh OUTDIR compare          # the paper design for CMP_S s
#                                                                  # of training, then the local one
#   bash experiments/device/train_local.sh OUTDIR continue STATE   # continue from STATE (a folder
#                                                                  # from an earlier run's OUTDIR/state)
# OUTDIR gets state/ (state.json, state_NNN.npz), logs.tgz (loss.jsonl and logs of every run) and
# the printed held-out success. CALL_LIMIT_S: the run's limit (585 s).
set -u
out=${1:?outdir}; mode=${2:-continue}; state_in=${3:-}
limit=${CALL_LIMIT_S:-585}; cmp_s=${CMP_S:-130}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
nvidia-smi --query-gpu=name --format=csv,noheader
mkdir -p $out/state /tmp/runs
if [ "$mode" = compare ]; then
  echo "== paper design, ${cmp_s}s of training (at ${SECONDS}s)"
  python -m dippest_jax.cli train --config ${CONFIG_PAPER:-experiments/configs/dipper_paper_cmp.json} \
    --run-dir /tmp/runs/paper --max-wall-s $cmp_s --max-total-s $((cmp_s + 150)) \
    > /tmp/runs/paper.log 2>&1
  echo "== rc $? at ${SECONDS}s"; grep -h val_success /tmp/runs/paper/loss.jsonl
fi
resume=()
[ -n "$state_in" ] && resume=(--resume-from "$state_in")
echo "== local design (at ${SECONDS}s)"
python -m dippest_jax.cli train --config ${CONFIG_LOCAL:-experiments/configs/dipper_local.json} \
  --run-dir /tmp/runs/local "${resume[@]}" --state-out $out/state \
  --max-total-s $((limit - SECONDS - 45)) > /tmp/runs/local.log 2>&1
echo "== rc $? at ${SECONDS}s"
tr '\r' '\n' < /tmp/runs/local.log | grep -v '^train \|^data ' | tail -n 8
grep -h val_success /tmp/runs/local/loss.jsonl; tail -n 1 /tmp/runs/local/loss.jsonl
tar czf $out/logs.tgz -C /tmp/runs $(cd /tmp/runs && ls -d */loss.jsonl *.log */model/config.json)
ls -la $out $out/state; echo "== done at ${SECONDS}s"
