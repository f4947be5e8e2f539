#!/usr/bin/env bash
# Create .venv (once) and install uncle-bench with its test extras into it.
#
# torch is installed first, pinned (UNCLE_BENCH_TORCH, default 2.13.0), and only when the venv has
# none: an installed torch (e.g. a CUDA build on a GPU machine) is kept. Where it comes from:
#   1. UNCLE_BENCH_TORCH_INDEX set: that index (pip --index-url), e.g. a CUDA index
#      https://download.pytorch.org/whl/cu126 or a mirror.
#   2. An NVIDIA GPU visible (`nvidia-smi -L` lists one), or not Linux: pip's configured sources.
#      PyPI's Linux wheel is the CUDA build, its macOS and Windows wheels are CPU builds.
#   3. Otherwise, when pip's configured sources already offer the CPU build VERSION+cpu (a local
#      wheel folder or mirror, as on the project's CI machines): those sources, unchanged.
#   4. Otherwise PyTorch's CPU index https://download.pytorch.org/whl/cpu, so that pip does not
#      pull the multi-GB CUDA build onto a machine that cannot use it.
# Step 3 asks `pip index versions torch`, which reads index pages only (it downloads no wheel).
# The configured find-links and extra indexes still apply in steps 1 and 4.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
TORCH_VERSION=${UNCLE_BENCH_TORCH:-2.13.0}
CPU_INDEX=https://download.pytorch.org/whl/cpu

# Whether pip's configured sources list torch VERSION+cpu for this Python and platform.
configured_sources_offer_cpu_build() {
  local listing
  listing=$(.venv/bin/pip index versions torch 2>/dev/null) || return 1
  sed -n 's/^Available versions: //p' <<<"$listing" | tr ',' '\n' | tr -d ' ' \
    | grep -xF "${TORCH_VERSION}+cpu" >/dev/null
}

if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  index=""
  if [ -n "${UNCLE_BENCH_TORCH_INDEX:-}" ]; then
    index=$UNCLE_BENCH_TORCH_INDEX
  elif [ "$(uname -s)" = Linux ] && ! nvidia-smi -L >/dev/null 2>&1 \
      && ! configured_sources_offer_cpu_build; then
    index=$CPU_INDEX
  fi
  if [ -n "$index" ]; then
    echo "installing torch==$TORCH_VERSION from $index"
    .venv/bin/pip install --quiet --index-url "$index" "torch==$TORCH_VERSION"
  else
    echo "installing torch==$TORCH_VERSION from pip's configured sources"
    .venv/bin/pip install --quiet "torch==$TORCH_VERSION"
  fi
fi
.venv/bin/pip install --quiet -e ".[test]"
.venv/bin/python -c "import torch, uncle_bench; print('uncle-bench', uncle_bench.__version__, 'torch', torch.__version__)"
