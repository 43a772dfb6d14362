# Sourced by the bench_*.sh device scripts: OUTDIR check, environment, and part(), which runs
# one command under its own time limit and re-packs $res into OUTDIR/results.tgz after it, so a
# cut run still brings back what it has.
set -u
out=${1:?usage: $(basename "$0") OUTDIR}
res=/tmp/bench_results
mkdir -p "$res"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=$PWD:${PYTHONPATH:-}
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
# t SECONDS: a time limit scaled by SCALE (default 1; a CPU smoke test runs with less)
sc=${SCALE:-1}
t() { python -c "print(int($1 * $sc))"; }
part() {
  local limit=$1; shift; echo "== $* (limit ${limit}s)"; timeout "$limit" "$@"; echo "== rc $?"
  tar czf "$out/results.tgz" -C "$res" .
}
