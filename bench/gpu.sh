#!/usr/bin/env bash
# A short prepared GPU check (well under 5 minutes once the environment is set up): VGG16 conv5 extraction
# images/s at 480x640 in fp32 and AMP, and CAE training samples/s at batch 128, printed as a table.
# Usage on a GPU machine, from the repository root: bash bench/gpu.sh
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/python ] || bash environment/setup.sh
. .venv/bin/activate
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
timeout 280 python bench/gpu.py
