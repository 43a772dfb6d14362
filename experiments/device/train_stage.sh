#!/usr/bin/env bash
# One device call: train (or fine-tune) a checkpoint, then the quick evaluation on held-out maps.
#   bash experiments/device/train_stage.sh CONFIG MAX_WALL_S OUTDIR
# OUTDIR gets the model checkpoint (config.json, params.msgpack), loss.jsonl, eval.json, eval.md,
# contact_sheet.png. The orbax training state stays in /tmp (it does not come back).
set -u
cfg=${1:?config}; wall=${2:?max wall s}; out=${3:?outdir}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
nvidia-smi --query-gpu=name --format=csv,noheader
run=/tmp/run_$(basename "$cfg" .json)
python -m dippest_jax.cli train --config "$cfg" --run-dir "$run" --max-wall-s "$wall"
cp "$run/model/config.json" "$run/model/params.msgpack" "$run/loss.jsonl" "$out/"
python experiments/eval_global.py --checkpoint "$run/model" --n 500 --quick --horizon max \
  --out /tmp/eval_stage
cp /tmp/eval_stage/eval.json /tmp/eval_stage/eval.md /tmp/eval_stage/contact_sheet.png "$out/"
