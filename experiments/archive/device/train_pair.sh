#!/usr/bin/env bash
# One GPU run (<= 9.5 min): fine-tune the b/w checkpoint, then the colour-augmented one from
# it (a wall of 0 skips a run; both share one persistent compilation cache), then, if the call's time allows, the quick
# held-out evaluation of both.
#   [STAGE=stage3] bash experiments/device/train_pair.sh BW_WALL_S COLOUR_WALL_S OUTDIR [CALL_BUDGET_S]
# STAGE (default stage2) picks experiments/configs/dipper_{bw,colour}_$STAGE.json. OUTDIR gets
# dipper_bw_$STAGE.tgz and dipper_colour_$STAGE.tgz (config.json, params.msgpack, loss.jsonl of
# each) and, when the evaluation ran, eval.tgz (eval.json, eval.md, contact sheet).
# stage3: 28,000 b/w steps on fresh problems (data_seed 1) from checkpoints/dipper_bw. S6
# on an H100 measured ~45 s of data and start-up, 121 s of compiling (max_wall_s counts training
# only) and 59 steps/s, so the call stopped at step 23,948 (CALL_LIMIT_S below):
#   STAGE=stage3 CALL_LIMIT_S=585 bash experiments/device/train_pair.sh 430 0 OUTDIR 0
# then the colour run from that (5,000 steps; it reads /tmp/run_dipper_bw_stage3/model: the same
# machine, or carry the b/w result and point the config's init_from at it):
#   STAGE=stage3 bash experiments/device/train_pair.sh 0 100 OUTDIR 0
# STAGE=flat: the b/w run alone is experiments/configs/dipper_bw_flat.json, the pool="flatten"
# encoder from scratch, the first checkpoint's 12,000-step schedule (~3.5 min of training at
# 59 steps/s, plus ~3 min of data and compiling):
#   STAGE=flat bash experiments/device/train_pair.sh 400 0 OUTDIR 0
# Whatever the walls, each run also stops (resumably, weights saved) CALL_LIMIT_S (default 585)
# minus 25 s into the call, so the call ends inside the device's 600 s limit with its results.
set -u
bw_wall=${1:?bw wall s}; colour_wall=${2:?colour wall s}; out=${3:?outdir}; budget=${4:-570}
limit=${CALL_LIMIT_S:-585}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
nvidia-smi --query-gpu=name --format=csv,noheader
stage=${STAGE:-stage2}
for name in dipper_bw_$stage dipper_colour_$stage; do
  run=/tmp/run_$name
  wall=$bw_wall; [ $name = dipper_colour_$stage ] && wall=$colour_wall
  [ "$wall" = 0 ] && continue   # a wall of 0 skips that run
  echo "== $name (max wall ${wall}s, call at ${SECONDS}s)"
  python -m dippest_jax.cli train --config experiments/configs/$name.json --run-dir $run \
    --max-wall-s "$wall" --max-total-s $((limit - SECONDS - 25)) \
    --problems-cache /tmp/problems.npz > "$out/$name.log" 2>&1
  echo "== rc $? at ${SECONDS}s"; tr '\r' '\n' < "$out/$name.log" | grep -v '^train ' | tail -n 5
  tail -n 2 $run/loss.jsonl
  cp $run/loss.jsonl $run/model/
  tar czf "$out/${name}.tgz" -C $run/model .
done
left=$((budget - SECONDS))
echo "== eval (${left}s left of the call's ${budget}s)"
if [ $left -gt 60 ]; then
  timeout $left python experiments/eval_global.py --n 300 --quick --horizon max --out /tmp/eval_pair \
    --checkpoint /tmp/run_dipper_bw_$stage/model /tmp/run_dipper_colour_$stage/model \
    && tar czf "$out/eval.tgz" -C /tmp/eval_pair .
fi
echo "== done at ${SECONDS}s"
