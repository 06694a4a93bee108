#!/usr/bin/env bash
# Runs the whole test suite: installs what the build needs (scripts/setup.sh, quick when
# done), then `cargo test --workspace` and the Python gRPC client tests against the built
# binary. Extra arguments go to cargo test.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
./scripts/setup.sh
# shellcheck source=/dev/null
source .deps/env.sh
cargo test --workspace --locked "$@"
echo "::: Python gRPC client (tests/python) against target/debug/fa-ddqn"
cargo build --locked --bin fa-ddqn --quiet
FA_DDQN_BIN="$root/target/debug/fa-ddqn" .deps/py/bin/python -m unittest discover -s tests/python -v
