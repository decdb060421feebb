#!/usr/bin/env bash
# What one core per pytest-xdist worker saves (tests/conftest.py, `share_cores_between_workers`): two long test modules
# run as the suite runs them (`-n 2`, one module per worker), once with every worker's torch/OpenMP at all the
# cores (OMP_NUM_THREADS=$(nproc), which the conftest keeps) and once with the conftest's share (cores / workers),
# one after the other on this machine. Prints the machine, both wall times and their ratio.
# Nothing else should run meanwhile. Usage: bash bench/threads.sh [MODULE_A MODULE_B]
set -euo pipefail
cd "$(dirname "$0")/.."
a=${1:-tests/test_degrade.py} b=${2:-tests/test_reliability.py}
. .venv/bin/activate

run() {  # $1 the log's label, then the environment to run under; prints the seconds pytest took
  local t0 t1 log=/tmp/caevpr-threads-bench-$1.log
  shift
  t0=$(date +%s.%N)
  env "$@" python -m pytest "$a" "$b" -n 2 -q -p no:cacheprovider >"$log" 2>&1 \
    || { echo "bench/threads.sh: pytest failed, see $log" >&2; exit 1; }
  t1=$(date +%s.%N)
  awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.0f\n", b - a }'
}

all=$(run all OMP_NUM_THREADS="$(nproc)" MKL_NUM_THREADS="$(nproc)" OPENBLAS_NUM_THREADS="$(nproc)")
share=$(run share)
echo "# $a and $b in two pytest-xdist workers, on $(PYTHONPATH=bench:src python -c 'from limits import machine; print(machine())')"
awk -v a="$all" -v b="$share" -v n="$(nproc)" \
  'BEGIN { printf "| threads per worker | seconds |\n|---|---|\n| %d (all cores) | %d |\n| %d (cores / workers) | %d |\n| share / all | %.2f |\n", n, a, n / 2 < 1 ? 1 : n / 2, b, b / a }'
for label in all share; do  # where each run's time went: a module left running alone is the tail
  echo "## $label: the slowest (pytest --durations)"
  grep -E "^ *[0-9.]+s (setup|call) " "/tmp/caevpr-threads-bench-$label.log" | head -4
done
