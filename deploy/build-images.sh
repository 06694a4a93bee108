#!/usr/bin/env bash
# Builds the container image `fa-ddqn:latest` (one image for the replay, learner and actor
# services) without pulling anything: FROM scratch with the `fa-ddqn` binary and exactly the
# shared libraries it loads, found with `ldd` (glibc and libstdc++ from this machine,
# libtorch from .deps/). With a registry, tag and push the result as usual.
#
#   deploy/build-images.sh                  # cargo build --release, then the image
#   deploy/build-images.sh --binary PATH    # an already built binary (the compose test
#                                           # passes its debug build)
#   deploy/build-images.sh --tag NAME:TAG   # another image name
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
tag=fa-ddqn:latest
binary=
while [ $# -gt 0 ]; do
  case "$1" in
    --binary) binary=$2; shift 2 ;;
    --tag) tag=$2; shift 2 ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    *) echo "build-images: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
log() { printf '[build-images] %s\n' "$*" >&2; }

./scripts/setup.sh
# shellcheck source=/dev/null
source .deps/env.sh
if [ -z "$binary" ]; then
  log "cargo build --release --bin fa-ddqn"
  cargo build --release --locked --bin fa-ddqn
  binary=target/release/fa-ddqn
fi
[ -x "$binary" ] || { log "error: '$binary' is not an executable"; exit 1; }
command -v docker >/dev/null || { log "error: docker not found"; exit 1; }

stage=$(mktemp -d "${TMPDIR:-/tmp}/fa-ddqn-image.XXXXXX")
trap 'rm -rf "$stage"' EXIT
rootfs=$stage/rootfs
mkdir -p "$rootfs/usr/local/bin" "$rootfs/opt/fa-ddqn/lib" "$rootfs/tmp" \
  "$rootfs/etc/fa-ddqn" "$rootfs/runs" "$rootfs/checkpoints"
chmod 1777 "$rootfs/tmp"
# Debug info stays on the build machine; the image gets the code.
strip --strip-debug -o "$rootfs/usr/local/bin/fa-ddqn" "$binary"
# glibc resolves service names (replay, learner) through files, then DNS (Docker's resolver).
printf 'hosts: files dns\n' >"$rootfs/etc/nsswitch.conf"
# The processes run as root; iceoryx2 looks the user up.
printf 'root:x:0:0:root:/:/usr/local/bin/fa-ddqn\n' >"$rootfs/etc/passwd"
printf 'root:x:0:\n' >"$rootfs/etc/group"

# Every library ldd resolves: system ones at their own path (the loader's default search
# and the ELF interpreter path), the others (libtorch, its CUDA runtime stubs, libgomp)
# under /opt/fa-ddqn/lib, which the image's LD_LIBRARY_PATH names.
libs=$(ldd "$binary")
if grep -q 'not found' <<<"$libs"; then
  log "error: ldd cannot resolve every library of $binary:"; grep 'not found' <<<"$libs" >&2; exit 1
fi
while read -r path; do
  case "$path" in
    /lib/*|/lib64/*|/usr/lib/*) cp -L --parents "$path" "$rootfs" ;;
    *) cp -L "$path" "$rootfs/opt/fa-ddqn/lib/" ;;
  esac
done < <(awk '/=> \// { print $3 } /^\t\// { print $1 }' <<<"$libs")
# The wheel's libraries carry full symbol tables (libtorch_cpu: 431 MB, 358 MB without);
# the dynamic symbols the loader needs stay.
strip --strip-unneeded "$rootfs"/opt/fa-ddqn/lib/*
count=$(find "$rootfs" -name '*.so*' | wc -l)
log "staged the binary and $count shared libraries ($(du -sh "$rootfs" | cut -f1))"

docker build --quiet -t "$tag" -f deploy/Dockerfile "$stage" >/dev/null
size=$(docker image inspect -f '{{.Size}}' "$tag")
log "built $tag: $((size / 1000000)) MB"
