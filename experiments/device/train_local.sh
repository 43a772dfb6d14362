#!/usr/bin/env bash
# One GPU run (<= 9.5 min) of the local-feature DiPPeR (experiments/configs/dipper_local.json),
# resumable from one run to the next through a compact state (< 16 MiB a file):
#   bash experiments/device/train_local.sh OUTDIR train            # a fresh run of the local design
#   bash experiments/device/train_local.sh OUTDIR continue STATE   # continue from STATE (a folder
#                                                                  # from an earlier run's OUTDIR/state)
#   bash experiments/device/train_local.sh OUTDIR compare          # the paper design for CMP_S s
#                                                                  # of training, then the local one
# (compare leaves the local design little of the run: each design spends ~1-2 min on data and
# compiling before it trains.)
# OUTDIR gets state/ (state.json, state_NNN.npz), logs.tgz (loss.jsonl and logs of every run) and
# the printed held-out success. CALL_LIMIT_S: the run's limit (585 s). EVAL_S > 0 keeps that many
# seconds at the end for the evaluation of the trained model on the GPU: first
# sweep_guidance.py --record on the validation seed (guidance scales SCALES, default 5 10, with
# each route-valley weight of ROUTES, default 0, e.g. ROUTES="2 5" for a config with propagated
# fields, each progress weight of PROGRESS, default 0, band steps ITERS, default 256, blur
# scales SIGMAS, default 1, progress caps CAPS, default 1, route starts ROUTE_STARTS, default
# 0 0.2; the route noise ROUTE_NOISE, default 0.5, is recorded as given), then on the held-out
# seed eval_global.py --quick (DDIM-10, 1 and 8 samples) and ablate_map.py --guided (the
# blank-image ablation), both with the recorded guidance; 200 problems each (EVAL_N). Their tables go into logs.tgz, the evaluated model's
# config.json (its recorded guidance) to OUTDIR/model_config.json, their summary lines to the
# output.
# CONFIG_LOCAL picks another local-design config, e.g. experiments/configs/dipper_local_prop.json
# (propagated fields on a 50 px network). INIT warm-starts a fresh run from a model checkpoint
# folder's weights (dippest train --init-from), e.g. INIT=checkpoints/dipper_wave with
# CONFIG_LOCAL=experiments/configs/dipper_wave_100_gpu_ft.json (its network on 100 px images,
# 128 sweeps, batch 256) or dipper_wave_small_gpu_ft.json (the same weights on 50 px images, as
# they were trained: a warm start may change the image size and the sweep count).
# AUTOTUNE (default 0) is XLA's GPU autotuning level: with it on, compiling the four buckets'
# steps of dipper_local_fine.json took 373 s of a 570-s run on an H200 (2026-12-20), leaving
# one training step; the compile time is printed at the end.
set -u
out=${1:?outdir}; mode=${2:-train}; state_in=${3:-}
limit=${CALL_LIMIT_S:-585}; cmp_s=${CMP_S:-130}; eval_s=${EVAL_S:-0}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
export XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_autotune_level=${AUTOTUNE:-0}"
nvidia-smi --query-gpu=name --format=csv,noheader
rm -rf /tmp/runs; mkdir -p $out/state /tmp/runs  # a warm machine keeps /tmp: start clean
if [ "$mode" = compare ]; then
  echo "== paper design, ${cmp_s}s of training (at ${SECONDS}s)"
  python -m dippest_jax.cli train --config ${CONFIG_PAPER:-experiments/configs/dipper_paper_cmp.json} \
    --run-dir /tmp/runs/paper --max-wall-s $cmp_s --max-total-s $((cmp_s + 150)) \
    > /tmp/runs/paper.log 2>&1
  echo "== rc $? at ${SECONDS}s"; grep -h val_success /tmp/runs/paper/loss.jsonl
fi
resume=()
[ -n "$state_in" ] && resume=(--resume-from "$state_in")
[ -n "${INIT:-}" ] && [ -z "$state_in" ] && resume=(--init-from "$INIT")
echo "== local design (at ${SECONDS}s)"
python -m dippest_jax.cli train --config ${CONFIG_LOCAL:-experiments/configs/dipper_local.json} \
  --run-dir /tmp/runs/local "${resume[@]}" --state-out $out/state \
  --max-total-s $((limit - SECONDS - 45 - eval_s)) > /tmp/runs/local.log 2>&1
echo "== rc $? at ${SECONDS}s"
tr '\r' '\n' < /tmp/runs/local.log | grep -v '^train \|^data ' | tail -n 8
grep -h val_success /tmp/runs/local/loss.jsonl; tail -n 1 /tmp/runs/local/loss.jsonl
python -c "import json; m = json.load(open('/tmp/runs/local/model/config.json'))['metadata']; \
print({k: m.get(k) for k in ('steps', 'train_wall_s', 'compile_s', 'data_wall_s')})"
if [ "$eval_s" -gt 0 ]; then
  echo "== held-out evaluation (at ${SECONDS}s)"
  cfg=${CONFIG_LOCAL:-experiments/configs/dipper_local.json}
  python experiments/export_state.py --config $cfg --state $out/state --out /tmp/runs/model_eval \
    > /tmp/runs/export.log 2>&1
  n=${EVAL_N:-200}
  # the guidance first (validation seed), recorded into the model; then the held-out set with it
  timeout $((limit - SECONDS - 60)) python experiments/sweep_guidance.py --n $n \
    --scales ${SCALES:-5 10} --routes ${ROUTES:-0} --progress ${PROGRESS:-0} \
    --iters ${ITERS:-256} --sigmas ${SIGMAS:-1} --caps ${CAPS:-1} \
    --route-noises ${ROUTE_NOISE:-0.5} --route-starts ${ROUTE_STARTS:-0 0.2} --record \
    --checkpoint /tmp/runs/model_eval --out /tmp/runs/sweep > /tmp/runs/sweep.log 2>&1
  grep -h "scale" /tmp/runs/sweep.log | grep -v "^|" | tail -n 4
  timeout $((limit - SECONDS - 30)) python experiments/eval_global.py --quick --n $n \
    --checkpoint /tmp/runs/model_eval --out /tmp/runs/eval > /tmp/runs/eval.log 2>&1
  grep -h "success" /tmp/runs/eval.log | tail -n 4
  timeout $((limit - SECONDS - 15)) python experiments/ablate_map.py --n $n --samples 1,8 --guided \
    --checkpoint /tmp/runs/model_eval --out /tmp/runs/ablate > /tmp/runs/ablate.log 2>&1
  tail -n 8 /tmp/runs/ablate.log
  cp /tmp/runs/model_eval/config.json $out/model_config.json 2>/dev/null
fi
tar czf $out/logs.tgz -C /tmp/runs $(cd /tmp/runs && ls -d */loss.jsonl *.log */model/config.json \
  eval ablate sweep 2>/dev/null)
ls -la $out $out/state; echo "== done at ${SECONDS}s"
