#!/usr/bin/env bash
# Time the whole test suite (the README's test command, as .ci/run calls it) at two commits, one after the other
# on this machine (issue 46 item 5: "both measured in one sitting on the same machine"). Each commit runs in a
# fresh clone DIR/<label>/repo with ../shared linked beside it, as CI has it, and with its own pinned environment
# (environment/setup.sh, not timed: a commit's pins are part of what it costs). A clone is removed once timed,
# so only one environment (6.6 GB) is on disk at a time; the logs stay in DIR.
# Prints, per commit: the machine, pytest's last line and its slowest tests; then after / before, for the seconds
# and for the peak disk of pytest's temporary folders (sampled every 5 s with du: the miniatures' copied repositories,
# their outputs and DVC caches; a CI machine's disk is what ran out at 024f4f6).
# Nothing else should run meanwhile (a long run: pause it, kill -STOP -- -<its process group>).
# Usage: bash bench/suite.sh BEFORE AFTER [DIR, default /tmp/caevpr-suite-bench]
set -euo pipefail
cd "$(dirname "$0")/.."
src=$PWD
[[ $# -ge 2 ]] || { echo "usage: bash bench/suite.sh BEFORE AFTER [DIR]" >&2; exit 2; }
before=$(git rev-parse --short "$1") after=$(git rev-parse --short "$2")
dir=${3:-/tmp/caevpr-suite-bench}
if [[ -d $dir && -n $(ls -A "$dir") && ! -f $dir/suite-bench ]]; then  # only an earlier run of this script is removed
  echo "bench/suite.sh: $dir exists and is not an earlier suite bench (no suite-bench file in it); name another DIR" >&2; exit 2
fi
rm -rf "$dir" && mkdir -p "$dir" && touch "$dir/suite-bench"

time_suite() {  # $1 commit; prints the seconds pytest took and the peak MB of its temporary folders
  local rev=$1 home=$dir/$1
  mkdir -p "$home"
  [[ -e $src/../shared ]] && ln -s "$(cd "$src/../shared" && pwd)" "$home/shared"
  git clone -q "$src" "$home/repo"
  (cd "$home/repo" && git checkout -q "$rev" && bash environment/setup.sh >"$dir/setup-$rev.log" 2>&1)
  local t0 t1 sampler base=$dir/basetemp-$rev
  mkdir -p "$base"
  (while true; do du -sm "$base" 2>/dev/null | cut -f1; sleep 5; done) >"$dir/disk-$rev.log" &
  sampler=$!
  t0=$(date +%s.%N)
  # --basetemp: pytest's folders of this run only (pytest-xdist gives each worker its own folder under it)
  (cd "$home/repo" && . .venv/bin/activate && python -m pytest --basetemp="$base" >"$dir/pytest-$rev.log" 2>&1) || true  # failures are reported below
  t1=$(date +%s.%N)
  kill "$sampler" 2>/dev/null || true  # (it may have ended: seen once in session 59, which stopped the script)
  rm -rf "$home" "$base"
  awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.0f ", b - a }'
  sort -n "$dir/disk-$rev.log" | tail -1
}

read -r s_before d_before < <(time_suite "$before")
read -r s_after d_after < <(time_suite "$after")
echo "# the test suite (python -m pytest) at $before, then at $after, on $(PYTHONPATH="$src/bench:$src/src" "$src/.venv/bin/python" -c 'from limits import machine; print(machine())')"
for rev in "$before" "$after"; do
  echo "## $rev: $(tail -1 "$dir/pytest-$rev.log")"
  sed -n '/slowest/,/short test summary/p' "$dir/pytest-$rev.log" | sed '1d;$d' | head -12
done
echo
awk -v a="$s_before" -v b="$s_after" -v da="$d_before" -v db="$d_after" -v r1="$before" -v r2="$after" \
  'BEGIN { printf "| commit | seconds | peak disk of its temporary folders (MB) |\n|---|---|---|\n| %s (before) | %d | %d |\n| %s (after) | %d | %d |\n| after / before | %.2f | %.2f |\n", r1, a, da, r2, b, db, b / a, db / da }'
