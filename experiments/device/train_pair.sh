#!/usr/bin/env bash
# One device call (~9.5 min): fine-tune the b/w checkpoint, then the colour-augmented one from
# it, then the quick held-out evaluation of both.
#   bash experiments/device/train_pair.sh WALL_S_EACH OUTDIR
# OUTDIR gets bw.tgz and colour.tgz (config.json, params.msgpack, loss.jsonl of each) and
# eval.tgz (eval.json, eval.md, contact_sheet.png).
set -u
wall=${1:?max wall s per run}; out=${2:?outdir}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
nvidia-smi --query-gpu=name --format=csv,noheader
for name in dipper_bw_stage2 dipper_colour_stage2; do
  run=/tmp/run_$name
  python -m dippest_jax.cli train --config experiments/configs/$name.json --run-dir $run \
    --max-wall-s "$wall" --problems-cache /tmp/problems.npz 2>&1 | tr '\r' '\n' | grep -v '^train ' || true
  tail -n 2 $run/loss.jsonl
  cp $run/loss.jsonl $run/model/
  tar czf "$out/${name}.tgz" -C $run/model .
done
timeout 110 python experiments/eval_global.py --n 500 --quick --horizon max --out /tmp/eval_pair \
  --checkpoint /tmp/run_dipper_bw_stage2/model /tmp/run_dipper_colour_stage2/model
tar czf "$out/eval.tgz" -C /tmp/eval_pair .
