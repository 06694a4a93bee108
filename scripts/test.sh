#!/usr/bin/env bash
# Runs the whole test suite: installs what the build needs (scripts/setup.sh, quick when
# done), then `cargo test --workspace`, the Python tests (gRPC client, weights files, deploy/
# manifests) against the built binary, and, where a Docker Engine answers, the compose
# cluster test (tests/compose.rs, ignored by plain cargo test). Extra arguments go to cargo
# test and skip the Docker test. FA_DDQN_DOCKER_TESTS=1 makes a missing Docker Engine an
# error (CI sets it); =0 skips the Docker test.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
./scripts/setup.sh
# shellcheck source=/dev/null
source .deps/env.sh
cargo test --workspace --locked "$@"
echo "::: Python tests (tests/python) against target/debug/fa-ddqn"
# The binary the integration tests run (a no-op after a full `cargo test --workspace`; a
# plain `cargo build` would unify features differently and rebuild most dependencies).
cargo test --workspace --locked --no-run --quiet
FA_DDQN_BIN="$root/target/debug/fa-ddqn" .deps/py/bin/python -m unittest discover -s tests/python -v

docker_tests=${FA_DDQN_DOCKER_TESTS:-auto}
if [ $# -gt 0 ] || [ "$docker_tests" = 0 ]; then
  echo "::: docker compose cluster test skipped (arguments given or FA_DDQN_DOCKER_TESTS=0)"
elif docker info >/dev/null 2>&1; then
  echo "::: docker compose cluster (tests/compose.rs, --ignored: needs Docker)"
  # The whole workspace with a name filter, not `--test compose`: the same feature set as
  # above, so nothing is rebuilt.
  cargo test --workspace --locked -- --ignored --test-threads=1 compose_cluster
elif [ "$docker_tests" = 1 ]; then
  echo "error: FA_DDQN_DOCKER_TESTS=1 but no Docker Engine answers (docker info)" >&2
  exit 1
else
  echo "::: docker compose cluster test skipped: no Docker Engine answers (docker info)"
fi
