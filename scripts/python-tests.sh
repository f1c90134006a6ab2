#!/usr/bin/env bash
# Builds and installs the Python package (python/, pyo3 + maturin) into a virtual environment
# as a user's `pip install ./python` does, with the pinned test clients of
# python/requirements-test.txt (Gymnasium, Stable-Baselines3 with torch, Ray Tune, Optuna,
# pytest), then runs its pytest suite (the Ray tests start a multi-node cluster on this
# machine). Idempotent: a second run reuses the environment and rebuilds the package.
#
# The suite compares the Python envs with the `coopmerge` CLI, which it finds at
# target/release/coopmerge (or $COOPMERGE_BIN): run `cargo build --release` first.
#
# `--install-only` stops after installing the test clients (what .ci/run starts early, beside
# its first compiles: the download waits on the network, the compiles on the CPUs);
# `--build-only` stops after building the package, `--test-only` runs the suite on the package
# built before (.ci/run runs the suite beside the libtorch backend's compile).
#
# Environment: PYTHON (default python3), COOPMERGE_VENV (default <repo>/.venv).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
python="${PYTHON:-python3}"
venv="${COOPMERGE_VENV:-$root/.venv}"
cd "$root"

if [ ! -x "$venv/bin/python" ]; then
  echo "python-tests: creating $venv"
  "$python" -m venv "$venv"
fi
# maturin's PEP 517 hooks call `maturin` by name: the environment's bin comes first.
export PATH="$venv/bin:$PATH"
# uv installs the 3 GB of torch and its CUDA libraries several times faster than pip.
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check uv==0.13.15
uv() { "$venv/bin/python" -m uv "$@"; }
echo "python-tests: installing the test clients (python/requirements-test.txt) ($(date -u +%T))"
uv pip install --quiet --python "$venv/bin/python" -r python/requirements-test.txt
if [ "${1:-}" = "--install-only" ]; then
  exit 0
fi
if [ "${1:-}" != "--test-only" ]; then
  echo "python-tests: pip install ./python (maturin builds the extension module) ($(date -u +%T))"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-build-isolation \
    --force-reinstall --no-deps ./python
fi
if [ "${1:-}" = "--build-only" ]; then
  exit 0
fi
export COOPMERGE_BIN="${COOPMERGE_BIN:-$root/target/release/coopmerge}"
# From the repository root, not from python/: there `import coopmerge` would find the source
# folder python/coopmerge (without the compiled module) before the installed package.
echo "python-tests: pytest ($(date -u +%T))"
"$venv/bin/python" -m pytest python/tests -q -p no:cacheprovider
