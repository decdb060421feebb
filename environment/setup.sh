#!/usr/bin/env bash
# Make .venv with the pinned environment, install caevpr in editable mode and register the Jupyter
# kernel "caevpr" that papermill runs the stage notebooks with. Idempotent: when .venv is already up to
# date with the pins it does nothing (a stamp holds the hash of the pins and of pyproject.toml).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3
VENV=.venv
STAMP=$VENV/.caevpr-setup
want=$(cat environment/requirements.txt pyproject.toml | sha256sum | cut -d' ' -f1)

# dvc plots show with vega inlined (DVC's page loads it from a CDN): this clone's plots.html_template
plots_template() {
  [ -f .dvc/plots_template.html ] && return 0
  "$VENV/bin/python" environment/plots_template.py .dvc/plots_template.html
  "$VENV/bin/python" -m dvc config --local plots.html_template plots_template.html
}

if [ -x "$VENV/bin/python" ] && [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] \
   && "$VENV/bin/python" -c "import caevpr" 2>/dev/null; then
  plots_template
  echo "environment: .venv is up to date"
  exit 0
fi

echo "environment: setting up .venv with $($PYTHON --version) (torch is large; the first run takes minutes)"
# Disk first, for a fresh install: the pins take 6.6 GB in .venv and 7.3 GB at the peak of pip's install (measured
# on x86_64, torch's CUDA build); pip's own "No space left on device" comes minutes in and names no folder.
need_mb=${CAEVPR_SETUP_NEED_MB:-8000}
"$VENV/bin/python" -c "import torch" 2>/dev/null && need_mb=0
for dir in . "${TMPDIR:-/tmp}"; do
  free_mb=$(df -Pm "$dir" | awk 'NR==2 {print $4}')
  if [ "$free_mb" -lt "$need_mb" ]; then
    echo "environment: $(cd "$dir" && pwd) has $free_mb MB free; installing the pinned environment needs about $need_mb MB" \
         "(6.6 GB in .venv, 7.3 GB at the peak). Free some space and rerun bash environment/setup.sh" >&2
    exit 1
  fi
done
[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"
rm -f "$STAMP"
quiet() { grep -v -E "is ignored: it is neither a file nor a directory" || true; }
"$VENV/bin/python" -m pip install -q -r environment/requirements.txt 2>&1 | quiet
"$VENV/bin/python" -m pip install -q --no-deps -e . 2>&1 | quiet
"$VENV/bin/python" -m ipykernel install --sys-prefix --name caevpr --display-name "caevpr (.venv)" >/dev/null
"$VENV/bin/python" -c "import caevpr, torch, papermill, dvc" # fail here, not later, if something is missing
rm -f .dvc/plots_template.html  # remade from the pinned package
plots_template
echo "$want" > "$STAMP"
echo "environment: ready (activate with: . .venv/bin/activate)"
