#!/usr/bin/env bash
# Time a whole pipeline run: `dvc repro` from a fresh clone (after set-up, so the environment is not timed),
# then a second, no-op `dvc repro`, then each stage from its rendered notebook (papermill's duration).
# --config applies a configuration of the cloned commit first (caevpr config); --rev clones that
# commit instead of HEAD, so two commits can be timed back to back on one machine (issue 18:
# `--config configs/nordland.yaml --rev OLD`, then the same with --rev NEW).
# The clone is DIR/repo with DIR/shared linked to this checkout's ../shared, which configurations read.
# Usage: bash bench/pipeline.sh [--config configs/nordland.yaml] [--rev COMMIT] [DIR, default /tmp/caevpr-pipeline-bench]
set -euo pipefail
cd "$(dirname "$0")/.."
src=$PWD
config= rev=HEAD
while [[ $# -gt 0 && $1 == --* ]]; do
  case $1 in
    --config) config=$2; shift 2 ;;
    --rev) rev=$2; shift 2 ;;
    *) echo "bench/pipeline.sh: unknown option $1 (see the usage line at the top of this script)" >&2; exit 2 ;;
  esac
done
dir=${1:-/tmp/caevpr-pipeline-bench}
if [[ -d $dir && -n $(ls -A "$dir") && ! -d $dir/repo ]]; then  # only an earlier run of this script is removed
  echo "bench/pipeline.sh: $dir exists and is not an earlier bench folder (no repo/ in it); name another DIR" >&2; exit 2
fi
rm -rf "$dir" && mkdir -p "$dir"
[[ -e $src/../shared ]] && ln -s "$(cd "$src/../shared" && pwd)" "$dir/shared"
git clone -q "$src" "$dir/repo" && cd "$dir/repo" && git checkout -q "$rev"
[[ -z $config || -f $config ]] || { echo "bench/pipeline.sh: no configuration file $config at $rev" >&2; exit 2; }
rm -rf reports/* dvc.lock                       # the committed results: make the run compute everything
if [[ -d $src/.venv ]]; then ln -s "$src/.venv" .venv; else bash environment/setup.sh; fi
. .venv/bin/activate
export PYTHONPATH=$dir/repo/src                 # this clone's code, whichever checkout the venv was made in
export TORCHINDUCTOR_CACHE_DIR=$dir/inductor     # compile from cold, as a first run does (a warm cache from an
                                                # earlier run hid ~40 s of compilation in the features stage)
# the configuration command of the cloned commit (before the subpackages it was python -m caevpr.config)
if [[ -n $config && -f src/caevpr/config.py ]]; then python -m caevpr.config "$config"; elif [[ -n $config ]]; then python -m caevpr config "$config"; fi
log=$dir/repro.log
t0=$(date +%s.%N); dvc repro >"$log" 2>&1 || { tail -20 "$log"; exit 1; }; t1=$(date +%s.%N)
dvc repro >/dev/null 2>&1; t2=$(date +%s.%N)
# the machine is named by this checkout's bench/ and src/: an older --rev may lack caevpr.run.machine
echo "# ${config:-the default pipeline} at $(git rev-parse --short HEAD) on $(PYTHONPATH="$src/bench:$src/src" python -c 'from limits import machine; print(machine())')"
echo "| run | seconds | minutes |"
echo "|---|---|---|"
awk -v a="$t0" -v b="$t1" 'BEGIN { printf "| dvc repro (all stages) | %.0f | %.1f |\n", b - a, (b - a) / 60 }'
awk -v a="$t1" -v b="$t2" 'BEGIN { printf "| dvc repro again (no-op) | %.1f | |\n", b - a }'
echo
python "$src/bench/stages.py" reports
