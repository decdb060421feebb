#!/usr/bin/env bash
# A short prepared GPU check (under 10 minutes once the environment is set up): VGG16 conv5 extraction
# images/s at 480x640 in fp32 and AMP, and CAE training samples/s at batch 128, printed as a table; then the
# paper miniature (bench/miniature.py: configs/paper.yaml in miniature through dvc repro, on CUDA) stage by stage.
# Usage on a GPU machine, from the repository root: bash bench/gpu.sh
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/python ] || bash environment/setup.sh
. .venv/bin/activate
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
timeout 150 python bench/gpu.py || echo "bench/gpu.py stopped with exit status $? (124: its 150 s ran out); the miniature runs anyway"
timeout 420 python bench/miniature.py
