#!/usr/bin/env bash
# Installs libtorch for the `tch` backend (docs/architecture.md, "Q-network backends") and
# writes .libtorch.env, the `export` lines a shell sources before
#   cargo test -p coopmerge-algos --features tch
# Idempotent: a second run reuses the virtual environment and only rewrites .libtorch.env.
#
# libtorch comes from PyPI's torch 2.11.0 wheel (the version tch 0.24.0 pairs with). Only the
# CPU libraries are linked: the wheel's libtorch_cpu needs libcudart and libcupti at load time,
# so their two wheels are installed with it (`--no-deps`, 1.2 GB instead of the 4.7 GB of the
# full CUDA stack). The CPU libraries are linked through .libtorch/cpu, a folder of symlinks
# without libtorch_cuda, so the link does not need the rest of the CUDA stack; on a CUDA
# machine the backend loads that machine's libtorch_cuda at run time (scripts/gpu-bench.sh).
#
# Environment: PYTHON (default python3), COOPMERGE_LIBTORCH_DIR (default <repo>/.libtorch).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
dir="${COOPMERGE_LIBTORCH_DIR:-$root/.libtorch}"
python="${PYTHON:-python3}"
torch_version="2.11.0"
wheels=("torch==$torch_version" "nvidia-cuda-runtime==13.0.96" "nvidia-cuda-cupti==13.0.85")

if ! command -v "$python" >/dev/null 2>&1; then
  echo "setup-libtorch: $python not found; install Python 3 with venv and pip" >&2
  exit 1
fi
mkdir -p "$dir"
if [ ! -x "$dir/venv/bin/python" ]; then
  echo "setup-libtorch: creating $dir/venv"
  "$python" -m venv "$dir/venv"
fi
site="$("$dir/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
installed="$(sed -n 's/^__version__ = .\([0-9.]*\).*/\1/p' "$site/torch/version.py" 2>/dev/null || true)"
if [ "$installed" != "$torch_version" ] || [ ! -e "$site/nvidia/cu13/lib/libcudart.so.13" ] \
   || [ ! -e "$site/nvidia/cu13/lib/libcupti.so.13" ]; then
  echo "setup-libtorch: installing ${wheels[*]} (about 1.2 GB on disk)"
  "$dir/venv/bin/python" -m pip install --disable-pip-version-check --no-deps --quiet "${wheels[@]}"
else
  echo "setup-libtorch: torch $installed already installed in $dir/venv"
fi
for lib in libtorch_cpu.so libc10.so libtorch.so; do
  test -e "$site/torch/lib/$lib" || { echo "setup-libtorch: $site/torch/lib/$lib missing" >&2; exit 1; }
done

# The CPU-only view of libtorch that torch-sys links against.
cpu="$dir/cpu"
rm -rf "$cpu"
mkdir -p "$cpu/lib"
ln -s "$site/torch/include" "$cpu/include"
for f in "$site"/torch/lib/*.so*; do
  case "$(basename "$f")" in
    *cuda* | *nvrtc* | *nvshmem* | libtorch_python.so) ;;
    *) ln -s "$f" "$cpu/lib/" ;;
  esac
done
echo "$torch_version" > "$cpu/build-version"

env_file="$root/.libtorch.env"
tmp="$env_file.tmp"
cat > "$tmp" <<ENV
# written by scripts/setup-libtorch.sh; source it before building with --features tch
export LIBTORCH="$cpu"
export LIBTORCH_TORCH_LIB="$site/torch/lib"
export LD_LIBRARY_PATH="$cpu/lib:$site/nvidia/cu13/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
ENV
mv "$tmp" "$env_file"
echo "setup-libtorch: wrote $env_file (LIBTORCH=$cpu)"
