#!/usr/bin/env bash
# Installs what the build and the tests need, idempotently: libtorch (from the PyPI `torch`
# wheel, pinned to the version tch requires) into a project-local, git-ignored folder, a
# Python venv with the gRPC packages of tests/python, and `.deps/env.sh` with the environment
# tch needs at build and run time.
#
# Wheels are cached outside the clone, keyed by version, in
# ${FA_DDQN_CACHE:-$HOME/.cache/fa-ddqn}; a second run with the cache warm takes about a second.
# protoc needs no install: the proto crate builds with the vendored `protoc-bin-vendored`.
set -euo pipefail

# tch 0.24.0 links exactly libtorch 2.11.0 (see Cargo.toml and docs/toolchain.md).
TORCH_VERSION=2.11.0
# libtorch_cpu.so from the CUDA 13 wheel needs these two runtime libraries even on CPU.
CUDA_RUNTIME_VERSION=13.0.96
CUPTI_VERSION=13.0.85

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cache=${FA_DDQN_CACHE:-$HOME/.cache/fa-ddqn}
python=${PYTHON:-python3}
deps="$root/.deps"
install_dir="$deps/torch-$TORCH_VERSION"
stamp="$install_dir/.complete"

log() { printf '[setup] %s\n' "$*" >&2; }

if [ ! -f "$stamp" ]; then
  command -v "$python" >/dev/null || { log "error: $python not found (needed to fetch the torch wheel)"; exit 1; }
  command -v unzip >/dev/null || { log "error: unzip not found (apt-get install unzip)"; exit 1; }
  wheels="$cache/wheels/torch-$TORCH_VERSION"
  mkdir -p "$wheels"
  if ! ls "$wheels"/torch-"$TORCH_VERSION"-*.whl >/dev/null 2>&1 \
     || ! ls "$wheels"/nvidia_cuda_runtime-"$CUDA_RUNTIME_VERSION"-*.whl >/dev/null 2>&1 \
     || ! ls "$wheels"/nvidia_cuda_cupti-"$CUPTI_VERSION"-*.whl >/dev/null 2>&1; then
    log "downloading torch==$TORCH_VERSION wheels into $wheels"
    "$python" -m pip download --quiet --no-deps --only-binary=:all: -d "$wheels" \
      "torch==$TORCH_VERSION" "nvidia-cuda-runtime==$CUDA_RUNTIME_VERSION" \
      "nvidia-cuda-cupti==$CUPTI_VERSION"
  fi
  log "unpacking libtorch $TORCH_VERSION into $install_dir"
  mkdir -p "$deps"
  tmp=$(mktemp -d "$deps/.unpack.XXXXXX")
  trap 'rm -rf "$tmp"' EXIT
  unzip -q -o "$wheels"/torch-"$TORCH_VERSION"-*.whl 'torch/lib/*' 'torch/include/*' 'torch/version.py' -d "$tmp"
  unzip -q -o "$wheels"/nvidia_cuda_runtime-"$CUDA_RUNTIME_VERSION"-*.whl 'nvidia/*' -d "$tmp"
  unzip -q -o "$wheels"/nvidia_cuda_cupti-"$CUPTI_VERSION"-*.whl 'nvidia/*' -d "$tmp"
  # The wheel's libraries find the CUDA runtime through their RUNPATH ($ORIGIN/../../nvidia/...);
  # keep the same relative layout so the loader resolves them without extra paths.
  rm -rf "$install_dir"
  mv "$tmp" "$install_dir"
  trap - EXIT
  touch "$stamp"
fi

# The Python gRPC client of the tests (tests/python), in a venv keyed by its requirements.
requirements="$root/tests/python/requirements.txt"
pyenv="$deps/py"
req_sum=$(sha256sum "$requirements" | cut -c1-16)
if [ ! -f "$pyenv/.complete-$req_sum" ]; then
  log "installing the Python test client's packages into $pyenv"
  rm -rf "$pyenv"
  "$python" -m venv "$pyenv"
  "$pyenv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$requirements"
  touch "$pyenv/.complete-$req_sum"
fi

libtorch="$install_dir/torch"
cat > "$deps/env.sh.tmp" <<ENV
# Written by scripts/setup.sh: the environment tch needs at build and run time.
export LIBTORCH="$libtorch"
export LIBTORCH_CXX11_ABI=1
export LD_LIBRARY_PATH="$libtorch/lib:$install_dir/nvidia/cu13/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
ENV
mv "$deps/env.sh.tmp" "$deps/env.sh"
log "libtorch $TORCH_VERSION ready: source $deps/env.sh"
