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

libs=$(ldd "$binary")
if grep -q 'not found' <<<"$libs"; then
  log "error: ldd cannot resolve every library of $binary:"; grep 'not found' <<<"$libs" >&2; exit 1
fi
lib_paths=$(awk '/=> \// { print $3 } /^\t\// { print $1 }' <<<"$libs")

# The stage holds the binary and the libraries once (stripped in the copy, never beside it):
# in TMPDIR (or /tmp) where that has room, else in target/ (machines where /tmp is a small
# tmpfs: this project's CI once had 350 MB there). Refuse early, naming both folders, where
# neither has room: a full disk half-way through reads as a broken strip.
# shellcheck disable=SC2086 # one path per line, none with spaces (ldd's own output)
need_mb=$(( ($(du -cbL "$binary" $lib_paths | tail -1 | cut -f1) + 999999) / 1000000 ))
free_mb() { df -Pm "$1" | awk 'NR == 2 { print $4 }'; }
stage_parent=
tried=()
mkdir -p "$root/target"
for candidate in "${TMPDIR:-/tmp}" "$root/target"; do
  tried+=("$candidate: $(free_mb "$candidate") MB free")
  if [ "$(free_mb "$candidate")" -ge "$need_mb" ]; then stage_parent=$candidate; break; fi
done
if [ -z "$stage_parent" ]; then
  log "error: staging the image needs up to $need_mb MB in TMPDIR or target/, and neither has it ($(IFS=';'; echo "${tried[*]}"))"
  exit 1
fi
# The engine stores the image as well (as much again, on the same disk on one-disk machines).
docker_root=$(docker info -f '{{.DockerRootDir}}' 2>/dev/null || true)
if [ -d "$docker_root" ]; then
  want=$need_mb
  [ "$(stat -c %d "$docker_root")" = "$(stat -c %d "$stage_parent")" ] && want=$((2 * need_mb))
  if [ "$(free_mb "$docker_root")" -lt "$want" ]; then
    log "error: Docker's data root $docker_root has $(free_mb "$docker_root") MB free; the image needs up to $want MB there (the stage included where they share a disk)"
    exit 1
  fi
fi
stage=$(mktemp -d "$stage_parent/fa-ddqn-image.XXXXXX")
log "staging in $stage"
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
# The wheel's libraries carry full symbol tables (libtorch_cpu: 431 MB, 358 MB without):
# they are stripped on the way in, keeping the dynamic symbols the loader needs.
while read -r path; do
  case "$path" in
    /lib/*|/lib64/*|/usr/lib/*) cp -L --parents "$path" "$rootfs" ;;
    *) strip --strip-unneeded -o "$rootfs/opt/fa-ddqn/lib/$(basename "$path")" "$path" ;;
  esac
done <<<"$lib_paths"
count=$(find "$rootfs" -name '*.so*' | wc -l)
log "staged the binary and $count shared libraries ($(du -sh "$rootfs" | cut -f1))"

docker build --quiet -t "$tag" -f deploy/Dockerfile "$stage" >/dev/null
size=$(docker image inspect -f '{{.Size}}' "$tag")
log "built $tag: $((size / 1000000)) MB"
