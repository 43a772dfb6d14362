#!/usr/bin/env bash
# One GPU run (<= 9.5 min): train a shallower DiPPeR on the b/w recipe
# (experiments/configs/dipper_fast_NAME.json: dipper_bw.json's data, batch and optimiser, 16,000
# cosine steps, another down_dims; a config may warm-start the encoder with init_encoder_from),
# stopped by the call's time if it has not finished; then, as far as the call's time allows, the
# 1-env frame with it and one U-Net step of other depths. OUTDIR gets dipper_fast_NAME.tgz
# (config.json, params.msgpack, loss.jsonl), the log and the JSONs. NETS (';'-separated
# down_dims[/kK]) names the networks of the last part; CALL_LIMIT_S the call's limit (585 s):
#   bash experiments/device/train_fast.sh NAME OUTDIR [TRAIN_WALL_S]
set -u
name=${1:?network name, e.g. 64}; out=${2:?outdir}; wall=${3:-400}
limit=${CALL_LIMIT_S:-585}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
nvidia-smi --query-gpu=name --format=csv,noheader
run=/tmp/run_dipper_fast_$name
echo "== train dipper_fast_$name (max wall ${wall}s, call at ${SECONDS}s)"
python -m dippest_jax.cli train --config experiments/configs/dipper_fast_$name.json \
  --run-dir $run --max-wall-s "$wall" --max-total-s $((limit - SECONDS - 100)) \
  --problems-cache /tmp/problems.npz > "$out/train_fast_$name.log" 2>&1
echo "== rc $? at ${SECONDS}s"; tr '\r' '\n' < "$out/train_fast_$name.log" | grep -v '^train ' | tail -n 6
tail -n 2 $run/loss.jsonl
cp $run/loss.jsonl $run/model/
tar czf "$out/dipper_fast_$name.tgz" -C $run/model .
left=$((limit - SECONDS - 5))
echo "== 1-env frame (${left}s left)"
[ $left -gt 40 ] && timeout $left python experiments/bench_local.py --envs 1 \
  --schedulers ddim10,ddpm100 --reps 20 --budget $(( left > 130 ? 90 : left - 40 )) \
  --checkpoint $run/model --out "$out/bench_local_1env_fast_$name.json"
left=$((limit - SECONDS - 5))
echo "== U-Net steps of other depths (${left}s left)"
[ $left -gt 60 ] && timeout $left python experiments/bench_unet_step.py --paths 4 --horizons 64 \
  --impls pallas --reps 5 --networks "${NETS:-64,128,256;64;64/k9;128;128/k9;256}" \
  --out "$out/unet_step_nets.json"
echo "== done at ${SECONDS}s"
