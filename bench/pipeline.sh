#!/usr/bin/env bash
# Time the default pipeline: `dvc repro` from a fresh clone (after set-up, so the environment is not timed),
# then a second, no-op `dvc repro`, then each stage from its rendered notebook (papermill's duration).
# Usage: bash bench/pipeline.sh [clone folder, default /tmp/caevpr-pipeline-bench]
set -euo pipefail
cd "$(dirname "$0")/.."
src=$PWD
dst=${1:-/tmp/caevpr-pipeline-bench}
rm -rf "$dst" && git clone -q "$src" "$dst" && cd "$dst"
rm -rf reports/* dvc.lock                       # the committed results: make the run compute everything
ln -s "$src/.venv" .venv 2>/dev/null || bash environment/setup.sh
. .venv/bin/activate
export PYTHONPATH=$dst/src                      # this clone's code, whichever checkout the venv was made in
t0=$(date +%s.%N); dvc repro >/tmp/caevpr-pipeline-bench.log 2>&1; t1=$(date +%s.%N)
dvc repro >/dev/null 2>&1; t2=$(date +%s.%N)
python - "$t0" "$t1" "$t2" <<'PY'
import json, pathlib, sys
t0, t1, t2 = map(float, sys.argv[1:])
print(f"# default pipeline on {open('/proc/cpuinfo').read().split('model name')[1].split(':')[1].splitlines()[0].strip()}")
print(f"| run | seconds | minutes |\n|---|---|---|")
print(f"| dvc repro (all stages) | {t1 - t0:.0f} | {(t1 - t0) / 60:.1f} |")
print(f"| dvc repro again (no-op) | {t2 - t1:.1f} | |")
print("\n| stage notebook | seconds |\n|---|---|")
for nb in sorted(pathlib.Path("reports").glob("0*.ipynb")):
    print(f"| {nb.stem} | {json.loads(nb.read_text())['metadata']['papermill']['duration']:.0f} |")
PY
