#!/usr/bin/env bash
# Times learner updates of the libtorch backend on a CUDA machine, against that machine's own
# libtorch, and prints JSON (one object per configuration set; docs/benchmarks.md).
#
# Build here (torch 2.11.0 from scripts/setup-libtorch.sh):
#   source .libtorch.env && cargo build --release --features tch
# then on the GPU machine, from the repository root:
#   scripts/gpu-bench.sh            # or COOPMERGE_BIN=path/to/coopmerge scripts/gpu-bench.sh
# The binary links libtorch's CPU libraries only; libtorch_cuda is loaded at run time from
# TORCH_LIB (default: the lib folder of the `torch` that python3 imports).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="${COOPMERGE_BIN:-$root/target/release/coopmerge}"
if [ ! -x "$bin" ]; then
  echo "gpu-bench: $bin not found; build it with --features tch (see the header)" >&2
  exit 1
fi
if [ -z "${TORCH_LIB:-}" ]; then
  TORCH_LIB="$(python3 -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))')"
fi
test -e "$TORCH_LIB/libtorch_cuda.so" || { echo "gpu-bench: no libtorch_cuda.so in $TORCH_LIB" >&2; exit 1; }
export LD_LIBRARY_PATH="$TORCH_LIB${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export COOPMERGE_LIBTORCH_CUDA="$TORCH_LIB/libtorch_cuda.so"
updates="${UPDATES:-200}"
command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi --query-gpu=name,driver_version --format=csv,noheader >&2 || true
for device in cuda cpu; do
  "$bin" bench update --backend tch --device "$device" --net mlp --batch 32,256,4096 \
    --widths 64-32,256-256 --updates "$updates" --threads 0 --json
  "$bin" bench update --backend tch --device "$device" --net lstm --batch 32,256 \
    --trace-length 8,40 --updates "$updates" --threads 0 --json
done
"$bin" bench update --backend native --net mlp --batch 32,256,4096 --widths 64-32,256-256 \
  --updates "$updates" --json
"$bin" bench update --backend native --net lstm --batch 32,256 --trace-length 8,40 \
  --updates "$updates" --json
