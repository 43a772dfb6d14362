#!/usr/bin/env bash
# One device call (<= 9.5 min): fine-tune the b/w checkpoint, then the colour-augmented one from
# it (a wall of 0 skips a run; both share one persistent compilation cache), then, if the call's time allows, the quick
# held-out evaluation of both.
#   bash experiments/device/train_pair.sh BW_WALL_S COLOUR_WALL_S OUTDIR [CALL_BUDGET_S]
# OUTDIR gets dipper_bw_stage2.tgz and dipper_colour_stage2.tgz (config.json, params.msgpack,
# loss.jsonl of each) and, when the evaluation ran, eval.tgz (eval.json, eval.md, contact sheet).
set -u
bw_wall=${1:?bw wall s}; colour_wall=${2:?colour wall s}; out=${3:?outdir}; budget=${4:-570}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
nvidia-smi --query-gpu=name --format=csv,noheader
for name in dipper_bw_stage2 dipper_colour_stage2; do
  run=/tmp/run_$name
  wall=$bw_wall; [ $name = dipper_colour_stage2 ] && wall=$colour_wall
  [ "$wall" = 0 ] && continue   # a wall of 0 skips that run
  echo "== $name (max wall ${wall}s, call at ${SECONDS}s)"
  python -m dippest_jax.cli train --config experiments/configs/$name.json --run-dir $run \
    --max-wall-s "$wall" --problems-cache /tmp/problems.npz > "$out/$name.log" 2>&1
  echo "== rc $? at ${SECONDS}s"; tr '\r' '\n' < "$out/$name.log" | grep -v '^train ' | tail -n 5
  tail -n 2 $run/loss.jsonl
  cp $run/loss.jsonl $run/model/
  tar czf "$out/${name}.tgz" -C $run/model .
done
left=$((budget - SECONDS))
echo "== eval (${left}s left of the call's ${budget}s)"
if [ $left -gt 60 ]; then
  timeout $left python experiments/eval_global.py --n 300 --quick --horizon max --out /tmp/eval_pair \
    --checkpoint /tmp/run_dipper_bw_stage2/model /tmp/run_dipper_colour_stage2/model \
    && tar czf "$out/eval.tgz" -C /tmp/eval_pair .
fi
echo "== done at ${SECONDS}s"
