#!/usr/bin/env bash
# Create .venv (once) and install uncle-bench with its test extras into it.
# The CPU wheel of torch is installed first and pinned, so pip never pulls a multi-GB CUDA build;
# an existing torch in the venv (e.g. a CUDA build on a GPU machine) is kept.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  .venv/bin/pip install --quiet "torch==${UNCLE_BENCH_TORCH:-2.13.0}"
fi
.venv/bin/pip install --quiet -e ".[test]"
.venv/bin/python -c "import torch, uncle_bench; print('uncle-bench', uncle_bench.__version__, 'torch', torch.__version__)"
