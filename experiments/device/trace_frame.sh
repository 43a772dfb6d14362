#!/usr/bin/env bash
# Where the one-environment DiPPeST frame's time goes, kernel by kernel (~4 minutes):
#   bash experiments/device/trace_frame.sh OUTDIR
# Parts: experiments/trace_frame.py on checkpoints/dipper_wave_fast (unguided, as DiPPeST
# samples) 1. DDIM-5 with the GPU defaults (the Pallas wavefront); 2. DDIM-5 with XLA's
# wavefront; 3. DDIM-2; 4. DDIM-5 with its denoising scan unrolled (--unroll 5: no loop
# trips). Each writes its JSON (busy against wall time, kernels by total time)
# and its profiler folder. Results in OUTDIR/results.tgz; SCALE scales every time limit.
source "$(dirname "$0")/_bench_common.sh"
T="python experiments/trace_frame.py --reps 20"
part $(t 90) $T --scheduler ddim5 --out $res/trace_ddim5.json
part $(t 90) $T --scheduler ddim5 --wave-impl xla --out $res/trace_ddim5_xla.json
part $(t 90) $T --scheduler ddim2 --out $res/trace_ddim2.json
part $(t 90) $T --scheduler ddim5 --unroll 5 --out $res/trace_ddim5_unrolled.json
echo "== done at ${SECONDS}s"
